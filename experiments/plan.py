"""``rdrl plan``: which arms of a study are not in the ledger yet, what each costs, which fit a budget.

  rdrl plan --study pickcube_panda_v1                        # every arm: done / missing, estimated minutes
  rdrl plan --study pickcube_panda_v1 --budget-minutes 20    # the missing arms that fit, in queue order
  rdrl plan --study pickcube_panda_v1 --fit-minutes 20       # the step budget that makes the costliest arm ~20 min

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
The estimate is a plan, not a measurement: each filed arm records its real wall-clock. The ``1 seed`` column
is the estimate of one seed part (``rdrl arm --seed-index``, ``experiments.seed_parts``), R(1) in place of
R(seeds); an arm with parts filed shows how many, and its minutes are those of the parts still to run.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib

from experiments.common import CliError
from experiments.seed_parts import filed_parts
from experiments.study import REPO, Arm, Study, load_study, read_record, status

RECORDS = REPO / "benchmarks" / "results" / "update_throughput.json"
# rdrl train ran 1,450 seed-updates/s in its loop against 2,075 for the bare SAC update (8 seeds, H100, TF32,
# measured for issue 17): the loop's share until finished arms calibrate it.
LOOP_FACTOR = 0.70
COMPILE_S = 90.0  # env step + update + evaluation programs, first call (H100 records: 25-41 s env, ~5 s update)
CRITIC_PRETRAIN_COST = 2.0  # CQL / CalQL / MCQ step relative to one SAC update (sampled actions, two losses)


def arm_config(arm: Arm, study: Study):
    """The arm's variant config, as ``rdrl train`` builds it from the arm's flags (no file is read)."""
    from experiments.arm import train_argv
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
    return LOOP_FACTOR, "issue 17's measured 0.70 (no filed arm here with a bare-update record of its shape)", prepare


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


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rdrl plan", description="Missing arms of a study, their cost, a budget's pick.")
    p.add_argument("--study", required=True, help="a study file or a name in experiments/studies/")
    p.add_argument("--device", default="H100", help="device name in the benchmark records (default H100)")
    p.add_argument("--budget-minutes", type=float, default=None, help="pick the missing arms that fit, in order")
    p.add_argument("--fit-minutes", type=float, default=None,
                   help="print the step budget at which the costliest arm takes about this long")
    p.add_argument("--ledger", default=None, help="results ledger directory (default: the repository's results/)")
    p.add_argument("--devices", type=int, default=None, metavar="D",
                   help="project the missing arms onto one host of D such GPUs, stacked as rdrl sweep runs them "
                        "(experiments.plan_host)")
    p.add_argument("--scaling", type=pathlib.Path, default=None,
                   help="benchmarks.scaling records for --devices (default benchmarks/results/scaling.json)")
    p.add_argument("--steps", type=int, default=None, help="price another step budget than the study file's")
    p.add_argument("--json", action="store_true", help="print the plan as JSON")
    p.add_argument("--out", type=pathlib.Path, default=None, help="also write the JSON plan to this file")
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.devices is not None and args.devices < 1:
        parser.error("--devices must be positive")
    if args.steps is not None and args.steps < 1:
        parser.error("--steps must be positive")
    study = load_study(args.study)
    if args.steps is not None:
        import dataclasses

        study = dataclasses.replace(study, steps=args.steps)
    ledger = pathlib.Path(args.ledger) if args.ledger else REPO / "results"
    records = load_records(args.device, study.matmul_precision)
    factor, factor_basis, prepare = calibration(study, args.device, records, ledger)
    if args.fit_minutes is not None:
        steps, arm = fit_steps(study, args.fit_minutes, records, factor, prepare)
        print(f"{steps} env steps per seed keep every arm within {args.fit_minutes:g} min on {args.device} "
              f"(costliest: {arm.label}); the study file says {study.steps}")
        return 0
    done, stale, missing = status(study, ledger)
    if args.devices is not None:
        return _host(args, study, [a for a in study.arms() if a not in done], records, factor)
    rows, left = [], args.budget_minutes
    for arm in study.arms():
        e = estimate(arm, study, records, factor, prepare)
        one = estimate(arm.part(0), study, records, factor, prepare)["minutes"]
        state = "done" if arm in done else "stale" if arm in stale else "missing"
        parts = filed_parts(arm, ledger) if state != "done" else []
        if parts:  # what is left of an arm run seed by seed: its missing parts
            state, e = f"{len(parts)}/{arm.seeds} seeds", {**e, "minutes": one * (arm.seeds - len(parts))}
        pick = ""
        if state != "done" and left is not None:
            pick = "fits" if e["minutes"] <= left else "over"
            left -= e["minutes"] if pick == "fits" else 0.0
        rows.append({"arm": arm.label, "state": state, "pick": pick, **e, "seed_part_minutes": one})
    if args.json or args.out:
        _emit(args, {"study": study.name, "device": args.device, "loop_factor": factor,
                     "loop_factor_basis": factor_basis, "arms": rows})
        if args.json:
            return 0
    print(f"study {study.name}: {len(done)} of {len(rows)} arms in the ledger; {study.seeds} seeds x "
          f"{study.steps:,} env steps; estimates for {args.device}, {study.matmul_precision} "
          f"(loop factor {factor:.2f}: {factor_basis})")
    print(f"{'arm':<44} {'state':<8} {'critics':>7} {'utd':>4} {'updates/seed':>12} {'est. min':>8} {'1 seed':>6}"
          "  pick")
    for r in rows:
        print(f"{r['arm']:<44} {r['state']:<8} {r['critics']:>7} {r['utd']:>4g} {r['updates_per_seed']:>12,.0f} "
              f"{r['minutes']:>8.1f} {r['seed_part_minutes']:>6.1f}  {r['pick']}")
    todo = [r for r in rows if r["state"] != "done"]
    print(f"missing: {len(todo)} arms, {sum(r['minutes'] for r in todo):.1f} estimated device minutes")
    if args.budget_minutes is not None:
        fit = [r for r in todo if r["pick"] == "fits"]
        print(f"fit {args.budget_minutes:g} min: {', '.join(r['arm'] for r in fit) or 'none'} "
              f"({sum(r['minutes'] for r in fit):.1f} min)")
    return 0


def _emit(args, plan: dict) -> None:
    text = json.dumps(plan, indent=2)
    if args.json:
        print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")


def _host(args, study: Study, arms: list, records, factor: float) -> int:
    """``--devices``: the projection (a group shares its pretrainings, so the per-arm calibration is not used)."""
    from experiments.plan_host import SCALING, load_scaling, print_projection, project

    scaling = load_scaling(args.device, study.matmul_precision, args.scaling or SCALING)
    p = project(study, arms, args.devices, records, scaling, factor)
    plan = {"study": study.name, "device": args.device, "matmul_precision": study.matmul_precision,
            "steps": study.steps, "seeds": study.seeds, "loop_factor": factor, **p}
    if not args.json:
        print_projection(p, study, args.device)
    _emit(args, plan)
    return 0
