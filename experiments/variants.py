"""``rdrl variants``: list the paper's 119 valid variant names, or check names.

``rdrl variants`` prints every valid name, one per line (SAC, ``none-none-none-none``, first).
``rdrl variants NAME ...`` prints each valid name with its strategies and settings; an invalid name prints
one line with the reason and the nearest valid names, and the exit status is 2.
"""

from __future__ import annotations

import argparse
import sys


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rdrl variants", description=__doc__.splitlines()[0])
    p.add_argument("names", nargs="*", help="variant names to check (default: list them all)")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from rdrl_jax import variants

    if not args.names:
        print("\n".join(variants.list_variants()))
        return 0
    status = 0
    for name in args.names:
        try:
            c = variants.make_config(name)
        except ValueError as e:
            print(f"rdrl variants: {e}", file=sys.stderr)
            status = 2
            continue
        v = c.variant
        print(
            f"{v.name}: strategies {''.join(sorted(v.strategies)) or '-'}; critics {c.agent.num_critics}, "
            f"utd {c.train.utd:g}, prefill {v.prefill}, auxbc {v.auxbc}, pretrain {v.pretrain}, mixer {v.mixer}"
        )
    return status


if __name__ == "__main__":
    from experiments.errors import pipe_safe

    sys.exit(pipe_safe(main))
