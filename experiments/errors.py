"""How an ``rdrl`` command fails: bad input as one line and status 2 (:class:`CliError`, :class:`OneLineParser`), a
clean stop at ``--time-limit`` as status 3 (:class:`RunStopped`), a closed pipe as status 141 (:func:`pipe_safe`)."""

from __future__ import annotations

import argparse
import sys


class CliError(Exception):
    """A bad input: the CLI prints its message as one line and exits with status 2."""


class RunStopped(Exception):
    """A run stopped cleanly at its ``--time-limit`` after a checkpoint: exit status 3, continue with --resume."""

    EXIT_STATUS = 3

    def __init__(self, message: str, env_step: int, total: int):
        super().__init__(message)
        self.env_step, self.total = env_step, total


def fail(message: str) -> int:
    print(f"rdrl: error: {message}", file=sys.stderr)
    return 2


BROKEN_PIPE_STATUS = 141  # 128 + SIGPIPE: what a shell reports for a Unix tool whose reader went away


def pipe_safe(main, *args) -> int:
    """Runs ``main(*args)`` and flushes stdout; if the reader closed the pipe (``rdrl variants | head``), ends
    quietly with status 141 instead of a ``BrokenPipeError`` traceback.

    As the Python docs recommend (library/signal, "Note on SIGPIPE"): stdout is pointed at /dev/null, so that
    the interpreter's own flush at exit does not raise again.
    """
    import os

    try:
        status = main(*args)
        sys.stdout.flush()
        return status
    except BrokenPipeError:
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError):  # stdout without a file descriptor (captured in a test)
            pass
        return BROKEN_PIPE_STATUS


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports bad input as a single line (the valid choices included) and exits 2."""

    def error(self, message):  # overrides argparse.ArgumentParser.error
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        sys.exit(2)
