"""``rdrl plan --devices D``: the missing arms of a study projected onto one host of D GPUs.

On a host the arms do not run one by one: ``rdrl sweep`` stacks the variants that share a program
(``rdrl_jax.variants.stack_groups``) into one vmapped program of entries x seeds lanes, per setting. So the
projection first groups the missing arms that way, then prices each group two ways:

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
update_throughput.json`` (``costs.update_rate``); the loop factor is ``rdrl plan``'s. efficiency(D') is the
same-load efficiency measured by ``benchmarks.scaling`` on this device kind at D' devices, or at the next larger
count measured (``benchmarks/results/scaling.json``; the nearest measured shape by critics x batch slices); where
nothing is measured it is taken as 1.0 and the basis says so: the projection is then a lower bound on the sharded
time.
"""

from __future__ import annotations

import json
import math
import pathlib

from experiments.costs import COMPILE_S, CRITIC_PRETRAIN_COST, arm_config, arm_shape, update_rate
from experiments.study import REPO, Arm, Study
from rdrl_jax.sharding import usable_devices

SCALING = REPO / "benchmarks" / "results" / "scaling.json"


def load_scaling(device: str, precision: str, path: pathlib.Path = SCALING) -> list[dict]:
    """``benchmarks.scaling`` group records on ``device`` at ``precision`` that carry a same-load efficiency."""
    if not path.is_file():
        return []
    return [r for r in json.loads(path.read_text()) if device.lower() in str(r.get("device", "")).lower()
            and r.get("matmul_precision") == precision and r.get("role") == "group"
            and r.get("efficiency_same_load") is not None]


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
    return float(best["efficiency_same_load"]), (f"measured at {best['devices']} devices ({best['variant']}, "
                                                 f"{best['lanes_per_device']} lanes/device, {best['date'][:10]})")


def groups(study: Study, arms: list[Arm]) -> list[list[Arm]]:
    """``arms`` grouped as ``rdrl sweep`` stacks them: per setting, by shared program, in study order."""
    return [g for g, _ in grouped_configs(study, arms)]


def grouped_configs(study: Study, arms: list[Arm]) -> list[tuple[list[Arm], list]]:
    """:func:`groups` with each arm's variant config beside it (built once: pricing reads them too)."""
    from rdrl_jax import variants

    out = []
    for setting in dict.fromkeys(a.setting for a in arms):
        mine = [a for a in arms if a.setting == setting]
        configs = [arm_config(a, study) for a in mine]
        out += [([mine[i] for i in g], [configs[i] for i in g]) for g in variants.stack_groups(configs)]
    return out


def pretrain_seconds(group: list[Arm], study: Study, records, configs=None, seen: set | None = None
                     ) -> tuple[float, int]:
    """(seconds, count) of the group's distinct pretrainings: ``variants.prepare`` runs each (method, critics,
    steps) once per job and shares it between the entries (its cache), at the SAC shape's rate like
    ``costs.estimate`` (CQL-style methods twice that; not calibrated by filed arms: those were pretrained arm by
    arm). ``configs``: the arms' variant configs if already built; ``seen``: pretrainings earlier groups of the host
    ran (the pretraining store shares them): those are free here, and this group's are added."""
    from rdrl_jax import mixers, variants

    configs = configs or [arm_config(a, study) for a in group]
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
    sac_shape = {"critics": 2, "batch_slices": 1024, "horizon": c0.agent.horizon, "hidden": list(c0.agent.hidden)}
    sac_rate, _ = update_rate(records, sac_shape, group[0].seeds)
    return sum(runs.values()) * group[0].seeds / sac_rate, len(runs)


def price(group: list[Arm], study: Study, devices: int, records, scaling, loop_factor, configs=None,
          seen: set | None = None) -> dict:
    """One group's minutes sharded over ``devices`` and on one device, with their bases (``configs``: the arms'
    variant configs if already built; ``seen``: the pretrainings earlier groups pay, see ``pretrain_seconds``)."""
    configs = configs or [arm_config(a, study) for a in group]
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
    return {"setting": group[0].setting, "variants": [a.variant for a in group], "lanes": lanes,
            "devices_used": used, "lanes_per_device": per, "critics": shape["critics"],
            "utd": shape["utd"], "updates_per_seed": ups, "pretrainings": pretrainings, "pretrain_min": pre_s / 60.0,
            "sharded_min": sharded_s / 60.0, "one_device_min": one_s / 60.0, "efficiency": eff,
            "efficiency_basis": eff_basis, "rate_basis": basis}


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
    return {"devices": devices, "groups": rows, "arms": len(arms), "sharded_hours": sharded / 60.0,
            "queued_hours": queued / 60.0, "queued_assignment": assignment,
            "best": "sharded" if sharded <= queued * (1 + 1e-9) else "queued",
            "hours": min(sharded, queued) / 60.0,
            "efficiency_measured": any(not r["efficiency_basis"].startswith("unmeasured") for r in rows)}


def print_projection(p: dict, study: Study, device: str) -> None:
    print(f"study {study.name}: {p['arms']} missing arms in {len(p['groups'])} stacked programs, projected onto "
          f"{p['devices']} x {device} ({study.matmul_precision})")
    print(f"{'setting':<16} {'entries':>7} {'lanes':>5} {'GPUs':>4} {'critics':>7} {'utd':>4} "
          f"{'sharded min':>11} {'1-GPU min':>9}  first variant")
    for r in p["groups"]:
        print(f"{r['setting']:<16} {len(r['variants']):>7} {r['lanes']:>5} {r['devices_used']:>4} {r['critics']:>7} "
              f"{r['utd']:>4g} {r['sharded_min']:>11.1f} {r['one_device_min']:>9.1f}  {r['variants'][0]}")
    eff = sorted({r["efficiency_basis"] for r in p["groups"]})
    print(f"sharded (each group over the GPUs its lanes divide over, one after another): {p['sharded_hours']:.1f} h; "
          f"queued (whole groups per GPU, longest first): {p['queued_hours']:.1f} h; best: {p['best']}, "
          f"{p['hours']:.1f} h")
    print(f"scaling efficiency: {'; '.join(eff)}")
