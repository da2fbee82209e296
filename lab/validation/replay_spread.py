"""Open-loop replay counts under tiny perturbations, MJX against ManiSkill (lab/notes/xarm6_gripper.md,
*PhysX loses its own PushCube demos*).  A motion-planned demo replayed open loop in its own simulator succeeds by
construction, but moved by 1e-6 rad at the start PhysX itself loses some of them (``maniskill_chaos.py``), so one MJX
count against the recording mixes fidelity with chaos.  This compares the two simulators' perturbed replays demo by
demo: each demo's success probability on each side, the demos one side keeps and the other loses, and the gap in
the mean rate with a bootstrap interval over demos (paired: the same demo on both sides).

    python -m lab.validation.replay_spread runs/ms_chaos_PushCube.json runs/mjx_chaos_PushCube.json

The first file is ``maniskill_chaos.py --out``'s, the others ``what_if --perturb K [--first-seed S] --out``'s
(pooled).
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np


def compare(
    ms: np.ndarray, mjx: np.ndarray, *, keep: float = 0.75, lose: float = 0.25, n_boot: int = 10_000, seed: int = 0
) -> dict:
    """``ms`` [K1, E] and ``mjx`` [K2, E]: success at the end of each perturbed replay (rows) of each demo
    (columns).  A demo is *lost* by MJX when PhysX keeps it in at least ``keep`` of its replays and MJX in at most
    ``lose``, *gained* the other way round.  ``gap`` is MJX's mean rate minus PhysX's, with a 90 % percentile
    bootstrap interval from resampling demos."""
    ms, mjx = np.asarray(ms, bool), np.asarray(mjx, bool)
    if ms.ndim != 2 or mjx.ndim != 2 or ms.shape[1] != mjx.shape[1] or 0 in ms.shape or 0 in mjx.shape:
        raise ValueError(f"need [replays, demos] arrays over the same demos, got {ms.shape} and {mjx.shape}")
    p_ms, p_mjx = ms.mean(0), mjx.mean(0)
    diff = p_mjx - p_ms
    idx = np.random.default_rng(seed).integers(0, len(diff), (n_boot, len(diff)))
    lo, hi = np.percentile(diff[idx].mean(1), [5, 95])
    return {
        "demos": int(ms.shape[1]),
        "replays": [int(ms.shape[0]), int(mjx.shape[0])],
        "maniskill_counts": ms.sum(1).tolist(),
        "mjx_counts": mjx.sum(1).tolist(),
        "maniskill_rate": float(p_ms.mean()),
        "mjx_rate": float(p_mjx.mean()),
        "gap": float(diff.mean()),
        "gap_90ci": [float(lo), float(hi)],
        "lost": np.nonzero((p_ms >= keep) & (p_mjx <= lose))[0].tolist(),
        "gained": np.nonzero((p_mjx >= keep) & (p_ms <= lose))[0].tolist(),
        "p_maniskill": p_ms.round(3).tolist(),
        "p_mjx": p_mjx.round(3).tolist(),
    }


def load(path: pathlib.Path, *, perturbed_only: bool = True) -> np.ndarray:
    """[replays, demos] successes at the end from either tool's JSON; the unperturbed replay (which in ManiSkill
    is the recording itself) is left out unless ``perturbed_only`` is False."""
    d = json.loads(pathlib.Path(path).read_text())
    rows = []
    for r in d["replays"]:
        if "success_end" in r:  # maniskill_chaos.py
            if perturbed_only and r["seed"] is None:
                continue
            rows.append(r["success_end"])
        else:  # what_if.py
            if perturbed_only and not d.get("perturbed", False):
                continue
            rows.append(r["success_final_per_demo"])
    if not rows:
        raise ValueError(f"{path}: no perturbed replays in it")
    return np.array(rows, bool)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("maniskill", type=pathlib.Path, help="maniskill_chaos.py --out FILE")
    p.add_argument(
        "mjx",
        type=pathlib.Path,
        nargs="+",
        help="what_if --perturb K --out FILE; several files (other --first-seed) are pooled",
    )
    a = p.parse_args(argv)
    r = compare(load(a.maniskill), np.concatenate([load(f) for f in a.mjx]))
    E = r["demos"]
    print(
        f"{E} demos; successes at the end per perturbed replay: ManiSkill {r['maniskill_counts']}, "
        f"MJX {r['mjx_counts']}"
    )
    print(
        f"mean rate ManiSkill {r['maniskill_rate']:.3f}, MJX {r['mjx_rate']:.3f}; gap {r['gap']:+.3f} "
        f"(90 % interval {r['gap_90ci'][0]:+.3f} .. {r['gap_90ci'][1]:+.3f}); MJX / ManiSkill "
        f"{r['mjx_rate'] / max(r['maniskill_rate'], 1e-9):.2f}"
    )
    print(f"lost by MJX (PhysX >= 0.75, MJX <= 0.25): {r['lost']}; gained: {r['gained']}")
    print(
        "per demo, P(success) ManiSkill / MJX: "
        + ", ".join(f"{e}:{a_:.2f}/{b:.2f}" for e, (a_, b) in enumerate(zip(r["p_maniskill"], r["p_mjx"])))
    )


if __name__ == "__main__":
    main()
