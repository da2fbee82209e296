"""What the validation reports say about the machine they ran on.

XLA:CPU compiles for the host's vector instruction set, so the same program rounds differently on an AVX-512 host
and an AVX2 one. Most parity numbers do not notice (observations agree to ~1e-7 either way), but an open-loop
PushCube replay is chaotic: lab/notes/xarm6_gripper.md (*PhysX at its own 15 iterations*) saw 4-7 of 24 demo outcomes
change with ``XLA_FLAGS=--xla_cpu_max_isa=SSE4_2`` alone. A report that names the CPU and its widest vector set says
which numbers a rerun elsewhere may not reproduce.
"""

from __future__ import annotations

import os
import pathlib
import platform

# widest first (a name as /proc/cpuinfo's flags spell it)
ISA_ORDER = ("avx512f", "avx2", "avx", "sse4_2")


def widest_isa(flags) -> str:
    """The widest of :data:`ISA_ORDER` among ``flags`` (``/proc/cpuinfo``'s words), or ``"unknown"``."""
    have = set(flags)
    return next((isa for isa in ISA_ORDER if isa in have), "unknown")


def host_info(cpuinfo: pathlib.Path = pathlib.Path("/proc/cpuinfo")) -> dict:
    """``{"cpu": model name, "isa": widest vector set, "xla_flags": $XLA_FLAGS}`` of this machine."""
    fields: dict = {}
    try:
        for line in cpuinfo.read_text().splitlines():
            key, _, value = line.partition(":")
            fields.setdefault(key.strip(), value.strip())  # the first processor's
    except OSError:
        pass
    return {
        "cpu": fields.get("model name") or platform.processor() or "unknown",
        "isa": widest_isa(fields.get("flags", "").split()),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }
