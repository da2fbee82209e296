"""The cost model, in device minutes: of one study arm on one device (what ``rdrl plan`` prints and ``rdrl arm
--next --budget-minutes`` picks by) and of a study's missing arms on one host of D GPUs (``rdrl plan --devices
D``).

The estimate of an arm, on one device (``--device``, matched against the records' device names):

  minutes = (compile + pretraining + updates x seeds / (R(seeds) x loop_factor)) / 60

* R(seeds): seed-updates/s of the bare update of the arm's shape (critics, batch slices, horizon, hidden
  widths) measured by ``benchmarks.update_throughput`` on that device (``benchmarks/results/``), interpolated
  in log(seeds) between the measured seed counts;
* updates per seed: the loop's own count over the scheduled env steps (``rdrl_jax.driver.updates_until``: a burst of
  64 x UTD after every 64 env steps from learning starts on);
* loop_factor: the training loop's update rate over the bare update's (env steps, replay, evaluation),
  calibrated from the ledger's finished arms on that device when there are any, else ``LOOP_FACTOR``;
* pretraining: offline gradient steps at the SAC shape's rate (CQL-style methods count twice: the extra
  sampled actions), calibrated from finished arms' measured preparation time when available.
A seed part (``Arm.part``, one seed of the arm) is estimated with seeds = 1. The estimate is a plan, not a
measurement: each filed arm records its real wall-clock.

**A host** (``rdrl plan --devices D``). On a host of D GPUs the arms do not run one by one: ``rdrl sweep`` stacks
the variants that share a program (``rdrl_jax.variants.stack_groups``) into one vmapped program of entries x seeds
lanes, per setting. So the projection first groups the missing arms that way, then prices each group two ways:

* ``sharded``: the group's lanes spread over the D' <= D devices they divide over, as ``rdrl arm --group`` runs
  it (``rdrl_jax.sharding.usable_devices``: 3 lanes take 3 of 8 GPUs, the rest idle), groups one after another:
  minutes = compile + pretraining + updates x lanes/D' / (R(lanes/D') x efficiency(D') x loop_factor);
* ``queued``: each GPU takes whole groups on its own (no sharding), longest first onto the least-loaded GPU:
  the host's time is the busiest GPU's (the makespan); a group costs compile + pretraining + updates x lanes /
  (R(lanes) x loop_factor) there.

Pretraining counts each distinct pretraining once on the whole host, on one device, charged to the first group in
study order that needs it: ``variants.prepare`` shares them between a group's entries, and every arm and group
of the host shares them through the machine's pretraining store (``rdrl_jax.pretrain_store``, ``<runs>/
pretrained``; a worker that needs one another worker is computing waits for it).

R(n) is the bare update's seed-updates/s on one device at n lanes, from ``benchmarks/results/
update_throughput.json`` (:func:`update_rate`); the loop factor is ``rdrl plan``'s. efficiency(D') is the
same-load efficiency measured by ``benchmarks.scaling`` on this device kind at D' devices, or at the next larger
count measured (``benchmarks/results/scaling.json``; the nearest measured shape by critics x batch slices); where
nothing is measured it is taken as 1.0 and the basis says so: the projection is then a lower bound on the sharded
time.
"""

from __future__ import annotations

import json
import math
import pathlib

from experiments.arm_run import arm_config
from experiments.errors import CliError
from experiments.study import REPO, Arm, Study, read_record
from rdrl_jax import defaults
from rdrl_jax.sharding import usable_devices

RECORDS = REPO / "benchmarks" / "results" / "update_throughput.json"
# rdrl train ran 1,450 seed-updates/s in its loop against 2,075 for the bare SAC update (8 seeds, H100, TF32,
# measured for the first PickCube study): the loop's share until finished arms calibrate it.
LOOP_FACTOR = 0.70
COMPILE_S = 90.0  # env step + update + evaluation programs, first call (H100 records: 25-41 s env, ~5 s update)
CRITIC_PRETRAIN_COST = 2.0  # CQL / CalQL / MCQ step relative to one SAC update (sampled actions, two losses)
# The update shape pretraining is priced at: plain SAC's (the paper's critics and batch).
SAC_SHAPE = {"critics": defaults.NUM_CRITICS, "batch_slices": defaults.BATCH_SIZE}


def variant_of(arm: Arm, study: Study):
    """The arm's variant config, from its run config (``arm_run.arm_config``; no file is read)."""
    return arm_config(arm, study).variant_config(arm.variant)


def arm_shape(arm: Arm, study: Study, config=None) -> dict:
    """The numbers the estimate needs, read off the variant's config (``config``, else :func:`variant_of`)."""
    from rdrl_jax.driver import updates_until
    from rdrl_jax.jobs import scheduled_steps_of

    c = variant_of(arm, study) if config is None else config
    v = c.variant
    slices = c.agent.batch_size + (c.offline_batch if c.prefill else 0)
    pretrain = 0.0
    if v.pretrain != "none":
        pretrain += c.pretrain_steps * (1.0 if v.pretrain == "bc" else CRITIC_PRETRAIN_COST)
    if v.mixer != "none":
        pretrain += c.prior_steps
    steps = scheduled_steps_of(c.train, arm.steps)
    return {
        "interval": c.train.iterations_per_eval * c.train.steps_per_iteration,
        "critics": c.agent.num_critics,
        "utd": c.train.utd,
        "batch_slices": slices,
        "horizon": c.agent.horizon,
        "hidden": list(c.agent.hidden),
        "steps": steps,
        "updates_per_seed": updates_until(c.train, steps),
        "pretrain_updates": pretrain,
        "pretrain_kind": f"{v.pretrain}+{v.mixer}",
    }


def load_records(device: str, precision: str, path: pathlib.Path = RECORDS) -> list[dict]:
    """Whole-update records of the paper's body (flax Mish + LayerNorm) on ``device`` at ``precision``."""
    if not path.is_file():
        return []
    records = json.loads(path.read_text())
    return [
        r
        for r in records
        if device.lower() in str(r.get("device", "")).lower()
        and r.get("part") in (None, "update")
        and r.get("body") in (None, "mish")
        and r.get("matmul_precision") == precision
        and r.get("seed_updates_per_s")
    ]


def update_rate(records: list[dict], shape: dict, seeds: int) -> tuple[float, str]:
    """(seed-updates/s, basis) of the bare update at ``seeds``: log-linear in seeds between measured counts.

    Records of the exact shape are preferred; otherwise the closest in critics x batch slices, scaled by the
    ratio of that product (matmul work grows with both).
    """

    def work(r):
        return r["critics"] * r["batch_slices"]

    exact = [
        r
        for r in records
        if r["critics"] == shape["critics"]
        and r["batch_slices"] == shape["batch_slices"]
        and r["horizon"] == shape["horizon"]
        and list(r["hidden"]) == shape["hidden"]
    ]
    basis = "measured shape"
    pool = exact
    if not pool:
        if not records:
            raise CliError(
                "no update_throughput records for this device in benchmarks/results/update_throughput.json"
                "; run python -m benchmarks.update_throughput there first, or pass --device"
            )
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
    return (
        LOOP_FACTOR,
        ("the measured 0.70 of an 8-seed SAC loop (no filed arm here with a bare-update record of its shape)"),
        prepare,
    )


def estimate(arm: Arm, study: Study, records, loop_factor: float, prepare: dict) -> dict:
    shape = arm_shape(arm, study)
    n = arm.run_seeds  # a seed part runs one seed
    rate, basis = update_rate(records, shape, n)
    loop_s = shape["updates_per_seed"] * n / (rate * loop_factor)
    if shape["pretrain_kind"] in prepare:
        pre_s = prepare[shape["pretrain_kind"]]
    else:
        sac_rate, _ = update_rate(records, {**shape, **SAC_SHAPE}, n)
        pre_s = shape["pretrain_updates"] * n / sac_rate
    return {
        **shape,
        "rate": rate,
        "rate_basis": basis,
        "loop_s": loop_s,
        "pretrain_s": pre_s,
        "minutes": (COMPILE_S + pre_s + loop_s) / 60.0,
    }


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
        raise CliError(
            f"no step budget fits {minutes} minutes: even {unit} env steps cost "
            f"{worst(unit)[0]:.1f} min for {worst(unit)[1].label}"
        )
    return step, worst(step)[1]


# --- a host of D GPUs: groups as rdrl sweep stacks them ----------------------------------------------

SCALING = REPO / "benchmarks" / "results" / "scaling.json"


def load_scaling(device: str, precision: str, path: pathlib.Path = SCALING) -> list[dict]:
    """``benchmarks.scaling`` group records on ``device`` at ``precision`` that carry a same-load efficiency."""
    if not path.is_file():
        return []
    return [
        r
        for r in json.loads(path.read_text())
        if device.lower() in str(r.get("device", "")).lower()
        and r.get("matmul_precision") == precision
        and r.get("role") == "group"
        and r.get("efficiency_same_load") is not None
    ]


def efficiency(records: list[dict], devices: int, shape: dict) -> tuple[float, str]:
    """(same-load efficiency at ``devices``, basis): the measured record nearest in critics x batch slices, at
    ``devices`` or else at the next larger count measured (efficiency does not grow with devices: conservative)."""
    if devices == 1:
        return 1.0, "one device"
    larger = sorted({r["devices"] for r in records if r["devices"] >= devices})
    if not larger:
        return 1.0, f"unmeasured at {devices} devices (taken as 1.0: a lower bound)"
    pool = [r for r in records if r["devices"] == larger[0]]
    work = shape["critics"] * shape["batch_slices"]
    best = min(pool, key=lambda r: (abs(math.log(r["critics"] * r["batch_slices"] / work)), r["date"]))
    return float(best["efficiency_same_load"]), (
        f"measured at {best['devices']} devices ({best['variant']}, "
        f"{best['lanes_per_device']} lanes/device, {best['date'][:10]})"
    )


def groups(study: Study, arms: list[Arm]) -> list[list[Arm]]:
    """``arms`` grouped as ``rdrl sweep`` stacks them: per setting, by shared program, in study order."""
    return [g for g, _ in grouped_configs(study, arms)]


def grouped_configs(study: Study, arms: list[Arm]) -> list[tuple[list[Arm], list]]:
    """:func:`groups` with each arm's variant config beside it (built once: pricing reads them too)."""
    from rdrl_jax import variants

    out = []
    for setting in dict.fromkeys(a.setting for a in arms):
        mine = [a for a in arms if a.setting == setting]
        configs = [variant_of(a, study) for a in mine]
        out += [([mine[i] for i in g], [configs[i] for i in g]) for g in variants.stack_groups(configs)]
    return out


def pretrain_seconds(
    group: list[Arm], study: Study, records, configs=None, seen: set | None = None
) -> tuple[float, int]:
    """(seconds, count) of the group's distinct pretrainings: ``variants.prepare`` runs each (method, critics,
    steps) once per job and shares it between the entries (its cache), at the SAC shape's rate like
    ``costs.estimate`` (CQL-style methods twice that; not calibrated by filed arms: those were pretrained arm by
    arm). ``configs``: the arms' variant configs if already built; ``seen``: pretrainings earlier groups of the host
    ran (the pretraining store shares them): those are free here, and this group's are added."""
    from rdrl_jax import mixers, variants

    configs = configs or [variant_of(a, study) for a in group]
    seen = set() if seen is None else seen
    runs: dict = {}
    head = (group[0].setting, group[0].seeds, group[0].seed)
    for c in configs:
        wanted = [(m, c.pretrain_steps) for m in variants.pretrain_plan(c) if m is not None]
        if mixers.learning(c.variant.mixer).mixes:
            wanted.append((variants.PRIOR_METHOD, c.prior_steps))
        for m, steps in wanted:
            key = (*head, m, variants.pretrain_critics(m, c), steps, c.agent.hidden, c.pretrain_batch)
            if key not in seen:
                runs[key] = steps * (1.0 if m.startswith("bc") else CRITIC_PRETRAIN_COST)
    seen.update(runs)
    c0 = configs[0]
    sac_shape = {**SAC_SHAPE, "horizon": c0.agent.horizon, "hidden": list(c0.agent.hidden)}
    sac_rate, _ = update_rate(records, sac_shape, group[0].seeds)
    return sum(runs.values()) * group[0].seeds / sac_rate, len(runs)


def price(
    group: list[Arm], study: Study, devices: int, records, scaling, loop_factor, configs=None, seen: set | None = None
) -> dict:
    """One group's minutes sharded over ``devices`` and on one device, with their bases (``configs``: the arms'
    variant configs if already built; ``seen``: the pretrainings earlier groups pay, see ``pretrain_seconds``)."""
    configs = configs or [variant_of(a, study) for a in group]
    shape = arm_shape(group[0], study, configs[0])
    lanes = len(group) * group[0].seeds
    used = usable_devices(lanes, devices)
    per = lanes // used
    pre_s, pretrainings = pretrain_seconds(group, study, records, configs, seen)
    r_shard, basis = update_rate(records, shape, per)
    eff, eff_basis = efficiency(scaling, used, shape)
    r_one, _ = update_rate(records, shape, lanes)
    ups = shape["updates_per_seed"]
    sharded_s = COMPILE_S + pre_s + ups * per / (r_shard * eff * loop_factor)
    one_s = COMPILE_S + pre_s + ups * lanes / (r_one * loop_factor)
    return {
        "setting": group[0].setting,
        "variants": [a.variant for a in group],
        "lanes": lanes,
        "devices_used": used,
        "lanes_per_device": per,
        "critics": shape["critics"],
        "utd": shape["utd"],
        "updates_per_seed": ups,
        "pretrainings": pretrainings,
        "pretrain_min": pre_s / 60.0,
        "sharded_min": sharded_s / 60.0,
        "one_device_min": one_s / 60.0,
        "efficiency": eff,
        "efficiency_basis": eff_basis,
        "rate_basis": basis,
    }


def makespan(minutes: list[float], devices: int) -> tuple[float, list[list[int]]]:
    """Longest-first list scheduling of independent jobs onto ``devices`` machines: (the busiest one's load,
    the job indices each machine runs)."""
    loads, assignment = [0.0] * devices, [[] for _ in range(devices)]
    for i in sorted(range(len(minutes)), key=lambda i: -minutes[i]):
        k = loads.index(min(loads))
        loads[k] += minutes[i]
        assignment[k].append(i)
    return max(loads), assignment


def project(study: Study, arms: list[Arm], devices: int, records, scaling, loop_factor) -> dict:
    seen: set = set()  # pretrainings paid so far, in study order (the store shares them host-wide)
    rows = [price(g, study, devices, records, scaling, loop_factor, cs, seen) for g, cs in grouped_configs(study, arms)]
    sharded = sum(r["sharded_min"] for r in rows)
    queued, assignment = makespan([r["one_device_min"] for r in rows], devices)
    return {
        "devices": devices,
        "groups": rows,
        "arms": len(arms),
        "sharded_hours": sharded / 60.0,
        "queued_hours": queued / 60.0,
        "queued_assignment": assignment,
        "best": "sharded" if sharded <= queued * (1 + 1e-9) else "queued",
        "hours": min(sharded, queued) / 60.0,
        "efficiency_measured": any(not r["efficiency_basis"].startswith("unmeasured") for r in rows),
    }
