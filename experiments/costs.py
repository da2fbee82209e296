"""The cost model of a study arm, in device minutes: what ``rdrl plan`` prints and ``rdrl arm --next
--budget-minutes`` picks by (``experiments.plan_host`` prices whole hosts from the same pieces).

The estimate of an arm, on one device (``--device``, matched against the records' device names):

  minutes = (compile + pretraining + updates x seeds / (R(seeds) x loop_factor)) / 60

* R(seeds): seed-updates/s of the bare update of the arm's shape (critics, batch slices, horizon, hidden
  widths) measured by ``benchmarks.update_throughput`` on that device (``benchmarks/results/``), interpolated
  in log(seeds) between the measured seed counts;
* updates per seed: (scheduled env steps - learning starts) x UTD;
* loop_factor: the training loop's update rate over the bare update's (env steps, replay, evaluation),
  calibrated from the ledger's finished arms on that device when there are any, else ``LOOP_FACTOR``;
* pretraining: offline gradient steps at the SAC shape's rate (CQL-style methods count twice: the extra
  sampled actions), calibrated from finished arms' measured preparation time when available.
A seed part (``Arm.part``, one seed of the arm) is estimated with seeds = 1. The estimate is a plan, not a
measurement: each filed arm records its real wall-clock.
"""

from __future__ import annotations

import json
import math
import pathlib

from experiments.arm_run import train_argv
from experiments.common import CliError
from experiments.study import REPO, Arm, Study, read_record

RECORDS = REPO / "benchmarks" / "results" / "update_throughput.json"
# rdrl train ran 1,450 seed-updates/s in its loop against 2,075 for the bare SAC update (8 seeds, H100, TF32,
# measured for the first PickCube study): the loop's share until finished arms calibrate it.
LOOP_FACTOR = 0.70
COMPILE_S = 90.0  # env step + update + evaluation programs, first call (H100 records: 25-41 s env, ~5 s update)
CRITIC_PRETRAIN_COST = 2.0  # CQL / CalQL / MCQ step relative to one SAC update (sampled actions, two losses)


def arm_config(arm: Arm, study: Study):
    """The arm's variant config, as ``rdrl train`` builds it from the arm's flags (no file is read)."""
    from experiments.cli import build_parser
    from experiments.train import variant_config

    args = build_parser().parse_args(["train", *train_argv(arm, study, pathlib.Path("/nonexistent"))])
    return variant_config(arm.variant, args)


def arm_shape(arm: Arm, study: Study, config=None) -> dict:
    """The numbers the estimate needs, read off the variant's real config (as rdrl train builds it)."""
    from rdrl_jax.jobs import scheduled_steps_of

    c = arm_config(arm, study) if config is None else config
    v = c.variant
    slices = c.agent.batch_size + (c.offline_batch if c.prefill else 0)
    pretrain = 0.0
    if v.pretrain != "none":
        pretrain += c.pretrain_steps * (1.0 if v.pretrain == "bc" else CRITIC_PRETRAIN_COST)
    if v.mixer != "none":
        pretrain += c.prior_steps
    steps = scheduled_steps_of(c.train, arm.steps)
    return {"interval": c.train.iterations_per_eval * c.train.steps_per_iteration,
            "critics": c.agent.num_critics, "utd": c.train.utd, "batch_slices": slices, "horizon": c.agent.horizon,
            "hidden": list(c.agent.hidden), "steps": steps,
            "updates_per_seed": max(0, steps - c.train.learning_starts) * c.train.utd,
            "pretrain_updates": pretrain, "pretrain_kind": f"{v.pretrain}+{v.mixer}"}


def load_records(device: str, precision: str, path: pathlib.Path = RECORDS) -> list[dict]:
    """Whole-update records of the paper's body (flax Mish + LayerNorm) on ``device`` at ``precision``."""
    if not path.is_file():
        return []
    records = json.loads(path.read_text())
    return [r for r in records if device.lower() in str(r.get("device", "")).lower()
            and r.get("part") in (None, "update") and r.get("body") in (None, "mish")
            and r.get("matmul_precision") == precision and r.get("seed_updates_per_s")]


def update_rate(records: list[dict], shape: dict, seeds: int) -> tuple[float, str]:
    """(seed-updates/s, basis) of the bare update at ``seeds``: log-linear in seeds between measured counts.

    Records of the exact shape are preferred; otherwise the closest in critics x batch slices, scaled by the
    ratio of that product (matmul work grows with both).
    """
    def work(r):
        return r["critics"] * r["batch_slices"]

    exact = [r for r in records if r["critics"] == shape["critics"] and r["batch_slices"] == shape["batch_slices"]
             and r["horizon"] == shape["horizon"] and list(r["hidden"]) == shape["hidden"]]
    basis = "measured shape"
    pool = exact
    if not pool:
        if not records:
            raise CliError("no update_throughput records for this device in benchmarks/results/update_throughput.json"
                           "; run python -m benchmarks.update_throughput there first, or pass --device")
        target = shape["critics"] * shape["batch_slices"]
        nearest = min(records, key=lambda r: abs(math.log(work(r) / target)))
        pool = [r for r in records if work(r) == work(nearest) and r["hidden"] == nearest["hidden"]]
        basis = f"scaled from the {nearest['critics']}-critic x {nearest['batch_slices']}-slice records"
    by_seeds: dict[int, list[float]] = {}
    for r in pool:
        by_seeds.setdefault(int(r["seeds"]), []).append(float(r["seed_updates_per_s"]))
    points = sorted((s, max(v)) for s, v in by_seeds.items())  # the best run of each count: the card's rate
    rate = _interp_log(points, seeds)
    if basis != "measured shape":
        rate *= work(pool[0]) / (shape["critics"] * shape["batch_slices"])
    return rate, basis


def _interp_log(points: list[tuple[int, float]], x: int) -> float:
    if x <= points[0][0]:
        return points[0][1] * (x / points[0][0]) if x < points[0][0] else points[0][1]
    if x >= points[-1][0]:
        return points[-1][1]
    for (x0, y0), (x1, y1) in zip(points, points[1:]):
        if x0 <= x <= x1:
            t = (math.log(x) - math.log(x0)) / (math.log(x1) - math.log(x0))
            return y0 + t * (y1 - y0)
    return points[-1][1]


def calibration(study: Study, device: str, records: list[dict], ledger: pathlib.Path) -> tuple[float, str, dict]:
    """(loop factor, its basis, measured preparation seconds per pretrain kind) from finished arms."""
    ratios, prepare = [], {}
    for arm in (u for a in study.arms() for u in (a, *(a.part(k) for k in range(a.seeds)))):  # parts too
        rec = read_record(arm, ledger)
        if rec is None or device.lower() not in str(rec.get("device", "")).lower() or not rec.get("updates_per_s"):
            continue
        shape = arm_shape(arm, study)
        try:
            bare, basis = update_rate(records, shape, arm.run_seeds)
        except CliError:
            continue
        if basis == "measured shape":  # a ratio against a scaled guess would calibrate the guess, not the loop
            ratios.append(rec["updates_per_s"] / bare)
        if rec.get("prepare_s") is not None:
            prepare[shape["pretrain_kind"]] = float(rec["prepare_s"])
    if ratios:
        return sum(ratios) / len(ratios), f"measured on {len(ratios)} filed arm(s)", prepare
    return LOOP_FACTOR, ("the measured 0.70 of an 8-seed SAC loop (no filed arm here with a bare-update record "
                         "of its shape)"), prepare


def estimate(arm: Arm, study: Study, records, loop_factor: float, prepare: dict) -> dict:
    shape = arm_shape(arm, study)
    n = arm.run_seeds  # a seed part runs one seed
    rate, basis = update_rate(records, shape, n)
    loop_s = shape["updates_per_seed"] * n / (rate * loop_factor)
    if shape["pretrain_kind"] in prepare:
        pre_s = prepare[shape["pretrain_kind"]]
    else:
        sac_rate, _ = update_rate(records, {**shape, "critics": 2, "batch_slices": 1024}, n)
        pre_s = shape["pretrain_updates"] * n / sac_rate
    return {**shape, "rate": rate, "rate_basis": basis, "loop_s": loop_s, "pretrain_s": pre_s,
            "minutes": (COMPILE_S + pre_s + loop_s) / 60.0}


def fit_steps(study: Study, minutes: float, records, loop_factor, prepare) -> tuple[int, Arm]:
    """The largest step budget (whole evaluation intervals, as the loop schedules them) at which every arm is
    <= ``minutes``."""
    import dataclasses

    def worst(steps):
        s = dataclasses.replace(study, steps=steps)
        ests = [(estimate(a, s, records, loop_factor, prepare)["minutes"], a) for a in s.arms()]
        return max(ests, key=lambda e: e[0])

    step, unit = 0, arm_shape(study.arms()[0], study)["interval"]
    while worst(step + unit)[0] <= minutes and step < 10_000_000:
        step += unit
    if step == 0:
        raise CliError(f"no step budget fits {minutes} minutes: even {unit} env steps cost "
                       f"{worst(unit)[0]:.1f} min for {worst(unit)[1].label}")
    return step, worst(step)[1]
