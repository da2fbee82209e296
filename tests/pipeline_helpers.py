"""Shared by the pipeline tests: one tiny PointReach configuration (so every test and subprocess compiles the
same programs) and a persistent compilation cache, so a program compiled once is reused by the others."""

from __future__ import annotations

import os
import pathlib
import tempfile

# The CLI flags of the tiny run; tests that build trainers in-process parse these same flags.
TINY = [
    "--task",
    "PointReach",
    "--seeds",
    "2",
    "--num-envs",
    "8",
    "--hidden",
    "16",
    "16",
    "--batch-size",
    "32",
    "--learning-starts",
    "96",
    "--eval-every",
    "400",
    "--eval-envs",
    "4",
    "--eval-steps",
    "20",
    "--buffer-capacity",
    "2000",
    "--steps",
    "1152",
]
CACHE = pathlib.Path(os.environ.get("RDRL_TEST_JAX_CACHE", pathlib.Path(tempfile.gettempdir()) / "rdrl-test-jax-cache"))


def enable_compile_cache() -> dict:
    """Turns on jax's persistent cache in this process; returns the env vars that do it for subprocesses."""
    import jax

    CACHE.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(CACHE))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
    return {"JAX_COMPILATION_CACHE_DIR": str(CACHE), "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}


def tiny_args(*extra):
    from experiments.cli import build_parser

    return build_parser().parse_args(["train", *TINY, *extra])
