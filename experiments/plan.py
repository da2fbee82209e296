"""``rdrl plan``: which arms of a study are not in the ledger yet, what each costs, which fit a budget.

  rdrl plan --study pickcube_panda_v1                        # every arm: done / missing, estimated minutes
  rdrl plan --study pickcube_panda_v1 --budget-minutes 20    # the missing arms that fit, in queue order
  rdrl plan --study pickcube_panda_v1 --fit-minutes 20       # the step budget that makes the costliest arm ~20 min

The estimate of each arm is ``experiments.costs``' model (its docstring states it); the ``1 seed`` column is that
of one seed part (``rdrl arm --seed-index``, ``experiments.seed_parts``); an arm with parts filed shows how many,
and its minutes are those of the parts still to run.
"""

from __future__ import annotations

import argparse
import json
import pathlib

from experiments import costs
from experiments.study import REPO, Study, filed_parts, load_study, status


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rdrl plan", description="Missing arms of a study, their cost, a budget's pick.")
    p.add_argument("--study", required=True, help="a study file or a name in experiments/studies/")
    p.add_argument("--device", default="H100", help="device name in the benchmark records (default H100)")
    p.add_argument("--budget-minutes", type=float, default=None, help="pick the missing arms that fit, in order")
    p.add_argument(
        "--fit-minutes",
        type=float,
        default=None,
        help="print the step budget at which the costliest arm takes about this long",
    )
    p.add_argument("--ledger", default=None, help="results ledger directory (default: the repository's results/)")
    p.add_argument(
        "--devices",
        type=int,
        default=None,
        metavar="D",
        help="project the missing arms onto one host of D such GPUs, stacked as rdrl sweep runs them "
        "(experiments.costs)",
    )
    p.add_argument(
        "--scaling",
        type=pathlib.Path,
        default=None,
        help="benchmarks.scaling records for --devices (default benchmarks/results/scaling.json)",
    )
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
    records = costs.load_records(args.device, study.matmul_precision)
    factor, factor_basis, prepare = costs.calibration(study, args.device, records, ledger)
    if args.fit_minutes is not None:
        steps, arm = costs.fit_steps(study, args.fit_minutes, records, factor, prepare)
        print(
            f"{steps} env steps per seed keep every arm within {args.fit_minutes:g} min on {args.device} "
            f"(costliest: {arm.label}); the study file says {study.steps}"
        )
        return 0
    done, stale, missing = status(study, ledger)
    if args.devices is not None:
        return _host(args, study, [a for a in study.arms() if a not in done], records, factor)
    rows, left = [], args.budget_minutes
    for arm in study.arms():
        e = costs.estimate(arm, study, records, factor, prepare)
        one = costs.estimate(arm.part(0), study, records, factor, prepare)["minutes"]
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
        _emit(
            args,
            {
                "study": study.name,
                "device": args.device,
                "loop_factor": factor,
                "loop_factor_basis": factor_basis,
                "arms": rows,
            },
        )
        if args.json:
            return 0
    print(
        f"study {study.name}: {len(done)} of {len(rows)} arms in the ledger; {study.seeds} seeds x "
        f"{study.steps:,} env steps; estimates for {args.device}, {study.matmul_precision} "
        f"(loop factor {factor:.2f}: {factor_basis})"
    )
    print(
        f"{'arm':<44} {'state':<8} {'critics':>7} {'utd':>4} {'updates/seed':>12} {'est. min':>8} {'1 seed':>6}  pick"
    )
    for r in rows:
        print(
            f"{r['arm']:<44} {r['state']:<8} {r['critics']:>7} {r['utd']:>4g} {r['updates_per_seed']:>12,.0f} "
            f"{r['minutes']:>8.1f} {r['seed_part_minutes']:>6.1f}  {r['pick']}"
        )
    todo = [r for r in rows if r["state"] != "done"]
    print(f"missing: {len(todo)} arms, {sum(r['minutes'] for r in todo):.1f} estimated device minutes")
    if args.budget_minutes is not None:
        fit = [r for r in todo if r["pick"] == "fits"]
        print(
            f"fit {args.budget_minutes:g} min: {', '.join(r['arm'] for r in fit) or 'none'} "
            f"({sum(r['minutes'] for r in fit):.1f} min)"
        )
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
    scaling = costs.load_scaling(args.device, study.matmul_precision, args.scaling or costs.SCALING)
    p = costs.project(study, arms, args.devices, records, scaling, factor)
    plan = {
        "study": study.name,
        "device": args.device,
        "matmul_precision": study.matmul_precision,
        "steps": study.steps,
        "seeds": study.seeds,
        "loop_factor": factor,
        **p,
    }
    if not args.json:
        print_projection(p, study, args.device)
    _emit(args, plan)
    return 0


def print_projection(p: dict, study: Study, device: str) -> None:
    print(
        f"study {study.name}: {p['arms']} missing arms in {len(p['groups'])} stacked programs, projected onto "
        f"{p['devices']} x {device} ({study.matmul_precision})"
    )
    print(
        f"{'setting':<16} {'entries':>7} {'lanes':>5} {'GPUs':>4} {'critics':>7} {'utd':>4} "
        f"{'sharded min':>11} {'1-GPU min':>9}  first variant"
    )
    for r in p["groups"]:
        print(
            f"{r['setting']:<16} {len(r['variants']):>7} {r['lanes']:>5} {r['devices_used']:>4} {r['critics']:>7} "
            f"{r['utd']:>4g} {r['sharded_min']:>11.1f} {r['one_device_min']:>9.1f}  {r['variants'][0]}"
        )
    eff = sorted({r["efficiency_basis"] for r in p["groups"]})
    print(
        f"sharded (each group over the GPUs its lanes divide over, one after another): {p['sharded_hours']:.1f} h; "
        f"queued (whole groups per GPU, longest first): {p['queued_hours']:.1f} h; best: {p['best']}, "
        f"{p['hours']:.1f} h"
    )
    print(f"scaling efficiency: {'; '.join(eff)}")
