"""The ``rdrl`` console script: one subcommand per job.

Subcommands with their own argument parsers live in their own modules and get the remaining argv;
``rdrl --help`` lists them all. Bad input prints one line and exits with status 2 (no traceback).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import warnings

from experiments.errors import CliError, OneLineParser, RunStopped, fail, pipe_safe

# name -> (module with main(argv), one-line help)
DELEGATED = {
    "report": ("experiments.report", "AUC / SEI / per-component impact figures and report.md from result CSVs"),
    "variants": ("experiments.variants", "list the paper's valid variant names, or check one"),
    "pretrain": ("experiments.pretrain", "offline BC / CQL / CalQL / MCQ pretraining, seeds vmapped"),
    "plan": ("experiments.plan", "a study's arms not yet in the results ledger, their estimated device minutes"),
    "arm": ("experiments.arm", "run one arm of a study (resuming it) and file its table in the ledger"),
    "checkpoint": ("experiments.checkpoint", "a run's latest checkpoint as a small portable export, and back"),
    "export-actor": ("experiments.export_actor", "one seed's actor of a run as a small .npz + .json policy file"),
}


def build_parser() -> argparse.ArgumentParser:
    from experiments import train

    epilog = "\n".join(f"  {name:<12} {help_}" for name, (_, help_) in DELEGATED.items())
    parser = OneLineParser(
        prog="rdrl",
        description="Rainbow-DemoRL in JAX on MJX cube tasks.",
        epilog="more subcommands (each takes --help):\n" + epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    train.build_parser(sub)
    from experiments import demos, expert, sweep

    expert.build_parser(sub)
    demos.build_parser(sub)
    sweep.build_parser(sub)
    return parser


def main(argv=None) -> int:
    """The console script. Every subcommand, delegated ones included, runs inside ``pipe_safe``: a reader that
    closes the pipe early (``rdrl variants | head``) ends the command quietly with status 141, as for ``ls``."""
    return pipe_safe(_dispatch, argv)


def _dispatch(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    # brax imports jaxopt, which warns that it is unmaintained: not ours to fix, and not the user's. Only that
    # one warning is filtered; every other warning stays visible.
    warnings.filterwarnings("ignore", message="JAXopt is no longer maintained", category=DeprecationWarning)
    try:
        if argv and argv[0] in DELEGATED:
            module = importlib.import_module(DELEGATED[argv[0]][0])
            return module.main(argv[1:]) or 0
        parser = build_parser()
        args = parser.parse_args(argv)
        if args.command is None:
            parser.print_help()
            return 2
        return args.func(args) or 0
    except CliError as e:
        return fail(str(e))
    except RunStopped as e:
        print(f"rdrl: {e}", file=sys.stderr)
        return RunStopped.EXIT_STATUS
    except ImportError as e:
        from envs.physics_stack import IncompatiblePhysicsStack

        if isinstance(e, IncompatiblePhysicsStack):
            return fail(str(e))
        raise
    except KeyboardInterrupt:
        return fail("interrupted")


if __name__ == "__main__":
    sys.exit(main())
