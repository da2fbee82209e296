"""Where a jitted program's device time goes: per-kernel times from a JAX profiler trace, grouped by kind.

``profile(compiled, args, calls)`` runs ``compiled`` under ``jax.profiler.trace``, reads the trace back with
``jax.profiler.ProfileData`` (no TensorBoard needed) and sums the device's per-op times ("XLA Ops" line of
each ``/device:`` plane). Each op is classified from the optimised HLO text:

  * ``matmul``      cuBLAS / cuBLASLt custom calls and gemm fusions (Triton or cuBLAS), the FLOP-doing kernels
  * ``reduction``   input fusions (LayerNorm statistics, loss means, gradient sums over the batch)
  * ``elementwise`` loop fusions (activations, their derivatives, Adam, Polyak)
  * ``other``       copies, transposes, RNG, dynamic slices, ...

The record says how much of the wall time the device was busy (the rest is launch gaps and host time) and
which ops cost most, with the JAX source ops (``op_name`` metadata) they came from. On a CPU backend the
trace holds no device plane; the record then says so instead of inventing numbers.
"""

from __future__ import annotations

import collections
import glob
import re
import tempfile
import time

import jax

CATEGORIES = ("matmul", "reduction", "elementwise", "other")
_INSTR = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+) = .*?\b([a-z][\w\-]*)\(", re.M)


def classify_hlo(hlo_text: str) -> dict[str, tuple[str, str]]:
    """{instruction name: (category, op_name metadata)} for the fusions and custom calls of an HLO module."""
    out = {}
    for line in hlo_text.splitlines():
        m = _INSTR.match(line)
        if not m:
            continue
        name, opcode = m.groups()
        meta = re.search(r'op_name="([^"]*)"', line)
        op_name = meta.group(1) if meta else ""
        # the op's own attributes only: operand and called-computation names (%cublas-gemm.3 feeding a
        # LayerNorm sum) must not make a fusion look like a gemm
        own = re.sub(r"%[\w.\-]+", "", line).lower()
        if opcode == "custom-call":
            target = re.search(r'custom_call_target="([^"]*)"', line)
            t = target.group(1).lower() if target else ""
            cat = "matmul" if ("gemm" in t or "matmul" in t) else "other"
        elif opcode == "fusion":
            if "kind=kcustom" in own and ("gemm" in own or "gemm" in name):  # cuBLAS or Triton gemm fusions
                cat = "matmul"
            elif "kind=kinput" in own:
                cat = "reduction"
            elif "kind=kloop" in own:
                cat = "elementwise"
            else:
                cat = "other"
        else:
            cat = "other"
        out[name] = (cat, op_name)
    return out


def scope_of(op_name: str, scopes) -> str:
    """The deepest of ``scopes`` (named-scope names) on the ``op_name`` path, or "other".

    ``"jit(run)/while/body/forward/fwd_position/..."`` with scopes (forward, fwd_position) -> fwd_position.
    A scope opened right inside a transform shows as the transform's argument (``vmap(sense)``,
    ``transpose(jvp(MLP))``), so each path segment is split at its parentheses, innermost name first."""
    for part in reversed(op_name.split("/")):
        for name in reversed(re.split(r"[()]", part)):
            if name in scopes:
                return name
    return "other"


def summarize(events, hlo_text: str, wall_s: float, updates: int, top: int = 12, scopes=()) -> dict:
    """Aggregate ``events`` = [(op name, duration ns)] of ``updates`` updates into a per-update breakdown;
    with ``scopes`` (named-scope names, e.g. MJX's ``fwd_position``, ``solve``) also the time per scope."""
    kinds = classify_hlo(hlo_text)
    per_op = collections.defaultdict(float)
    counts = collections.Counter()
    for name, ns in events:
        per_op[name] += ns
        counts[name] += 1
    by_cat = dict.fromkeys(CATEGORIES, 0.0)
    for name, ns in per_op.items():
        by_cat[kinds.get(name, ("other", ""))[0]] += ns
    busy = sum(per_op.values())
    us = lambda ns: round(ns / 1e3 / updates, 2)  # noqa: E731  per-update microseconds
    ordered = sorted(per_op.items(), key=lambda kv: -kv[1])
    scoped = {}
    if scopes:
        by_scope = collections.defaultdict(float)
        for name, ns in per_op.items():
            by_scope[scope_of(kinds.get(name, ("", ""))[1], scopes)] += ns
        scoped["us_per_update_by_scope"] = {k: us(v) for k, v in sorted(by_scope.items(), key=lambda kv: -kv[1])}
    return {
        "updates_traced": updates,
        "wall_us_per_update": round(wall_s * 1e6 / updates, 2),
        "device_busy_us_per_update": us(busy),
        "device_busy_fraction": round(busy / 1e9 / wall_s, 4) if wall_s > 0 else None,
        "kernels_per_update": round(sum(counts.values()) / updates, 1),
        "us_per_update_by_category": {c: us(v) for c, v in by_cat.items()},
        "share_by_category": {c: round(v / busy, 4) if busy else None for c, v in by_cat.items()},
        "top_ops": [
            {
                "op": n,
                "category": kinds.get(n, ("other", ""))[0],
                "us_per_update": us(ns),
                "calls_per_update": round(counts[n] / updates, 2),
                "source": kinds.get(n, ("", ""))[1][-160:],
            }
            for n, ns in ordered[:top]
        ],
        # every op with at least 0.1 % of the busy time, so a record can be re-read without re-running it
        "ops": [
            [n, kinds.get(n, ("other", ""))[0], us(ns), round(counts[n] / updates, 2)]
            for n, ns in ordered
            if ns >= 1e-3 * busy
        ],
        **scoped,
    }


def format_profile(prof: dict, ops: int = 6, unit: str = "update") -> str:
    """A few indented lines for a terminal: the split per ``unit`` (an update, an env step) by category and
    scope, the top ops, the note."""
    lines = []
    if "us_per_update_by_category" in prof:
        cats = "  ".join(f"{c} {v:,.0f}" for c, v in prof["us_per_update_by_category"].items())
        lines.append(
            f"    us/{unit}: wall {prof['wall_us_per_update']:,.0f}  "
            f"busy {prof['device_busy_us_per_update']:,.0f}  {cats}"
        )
        if "us_per_update_by_scope" in prof:
            scopes = "  ".join(f"{k} {v:,.0f}" for k, v in prof["us_per_update_by_scope"].items())
            lines.append("    by scope: " + scopes)
        for op in prof["top_ops"][:ops]:
            lines.append(
                f"      {op['us_per_update']:8,.1f} us {op['category']:11s} {op['op'][:40]:40s} {op['source'][-70:]}"
            )
    if "note" in prof:
        lines.append(f"    profile: {prof['note']}")
    return "\n".join(lines)


def device_op_events(data) -> tuple[list[tuple[str, int]], list[str]]:
    """([(op name, duration ns)], [line names seen]) from the device planes of a ``ProfileData``.

    Where a plane has an "XLA Ops" line (one event per HLO op) that line is read. Otherwise (the raw GPU
    layout: one line per CUDA stream, one event per kernel) each kernel counts towards the HLO op named by
    its ``hlo_op`` stat, or towards its own name when it has none, so a fusion launching several kernels is
    summed, not split.
    """
    events, seen = [], []
    for plane in data.planes:
        if not plane.name.startswith("/device:"):
            continue
        lines = list(plane.lines)
        seen += [f"{plane.name}|{line.name}" for line in lines]
        xla_ops = [line for line in lines if line.name == "XLA Ops"]
        for line in xla_ops or lines:
            if not xla_ops and line.name.startswith(("XLA Modules", "Steps", "Framework", "Source")):
                continue  # derived lines span many kernels; counting them would double the time
            for e in line.events:
                stats = dict(e.stats)
                events.append((str(stats.get("hlo_op", e.name)), e.duration_ns))
    return events, seen


def profile(compiled, args, calls: int, updates_per_call: int, scopes=()) -> dict:
    """Trace ``calls`` calls of ``compiled(*args)`` (which must return its first argument's successor as
    its first output, e.g. a train state) and summarise the device time per update (and per named scope)."""
    state, rest = args[0], args[1:]
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d):
            t0 = time.perf_counter()
            for _ in range(calls):
                state, *out = compiled(state, *rest)
            jax.block_until_ready((state, out))
            wall = time.perf_counter() - t0
        files = glob.glob(f"{d}/**/*.xplane.pb", recursive=True)
        from jax.profiler import ProfileData

        events, seen = device_op_events(ProfileData.from_file(files[0])) if files else ([], [])
    if not events:
        return {
            "note": f"no device op events in the trace (backend {jax.default_backend()}): nothing to break down",
            "trace_lines": seen[:20],
        }
    rec = {
        **summarize(events, compiled.as_text(), wall, calls * updates_per_call, scopes=scopes),
        "trace_lines": seen[:20],
    }
    if any(name.startswith("command_buffer") for name, _ in events):
        # Seen on an H100 (jax 0.11.2): 99.9 % of the time sat in two command_buffer ops.
        rec["note"] = (
            "kernels ran inside CUDA-graph command buffers, which hide them; set "
            "XLA_FLAGS=--xla_gpu_enable_command_buffer= to see them one by one"
        )
    return rec
