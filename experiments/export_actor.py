"""``rdrl export-actor``: one seed's actor of a trained run as a small .npz + .json (``rdrl_jax.actor_export``).

  rdrl export-actor --run runs/expert/PickCube-panda --out experts/PickCube-panda.npz   # the best seed
  rdrl export-actor --run runs/train/PointReach --out actor.npz --seed 2

The best seed is the one ``rdrl expert`` saves the buffer of (highest final success, diverged seeds excluded).
``rdrl_jax.actor_export.load_policy(path)`` gives back the pure evaluation policy. Bad input: one line, exit 2.
"""

from __future__ import annotations

import argparse

from experiments.errors import CliError


def build_parser() -> argparse.ArgumentParser:
    from experiments.errors import OneLineParser

    p = OneLineParser(prog="rdrl export-actor", description=__doc__.splitlines()[0])
    p.add_argument("--run", required=True, metavar="DIR", help="an rdrl train / rdrl expert run directory")
    p.add_argument(
        "--out", required=True, metavar="FILE.npz", help="the actor's parameters; FILE.json is written beside it"
    )
    p.add_argument(
        "--seed",
        type=int,
        default=None,
        metavar="K",
        help="the run's seed K (default: the best seed, as rdrl expert picks it)",
    )
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    import envs
    from rdrl_jax.actor_export import export_actor

    try:
        meta = export_actor(args.run, args.out, seed=args.seed, make_env=envs.make)
    except ValueError as e:
        raise CliError(str(e).splitlines()[0]) from None
    print(
        f"wrote seed {meta['seed']} of {args.run} ({meta['algo']}, {meta['task']}-{meta['robot']}, final success "
        f"{meta['final_success']:.2f} at env step {meta['env_step']:,}) to {args.out} and its .json"
    )
    return 0
