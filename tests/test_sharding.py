"""Seeds sharded over 4 (forced host) devices give the same per-seed results as one device; seeds that do not
divide over the devices are one clear line and exit 2. Runs in a subprocess: the device count is fixed when
jax starts."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

from tests.pipeline_helpers import enable_compile_cache

SCRIPT = textwrap.dedent("""
    import contextlib, io, json, pathlib, sys
    import jax, numpy as np
    from experiments.cli import main
    from experiments.train import algo_job, run_config
    from rdrl_jax import driver, sharding
    from tests.pipeline_helpers import tiny_args

    assert len(jax.devices()) == 4, jax.devices()
    job = algo_job(run_config(tiny_args("--seeds", "4")), pathlib.Path("unused"))
    steps = 768
    four, c4 = driver.run(job.trainer, job.seed_keys, steps, mesh=sharding.seed_mesh())
    one, c1 = driver.run(job.trainer, job.seed_keys, steps, mesh=sharding.seed_mesh(jax.devices()[:1]))
    obs = four.seeds.buffer.obs
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        status = main(["train", *sys.argv[1:]])
    print(json.dumps({
        "buffer_devices": len(obs.sharding.device_set), "buffer_spec": str(obs.sharding.spec),
        "block": list(obs.addressable_shards[0].data.shape),
        "one_devices": len(one.seeds.buffer.obs.sharding.device_set),
        "success4": np.asarray(c4.success).tolist(), "success1": np.asarray(c1.success).tolist(),
        "ret4": np.asarray(c4.ret).tolist(), "ret1": np.asarray(c1.ret).tolist(),
        "steps": np.asarray(c4.env_step).tolist(), "status": status, "stderr": err.getvalue()}))
""")


def test_four_devices_match_one(tmp_path):
    env = {
        **os.environ,
        **enable_compile_cache(),
        "XLA_FLAGS": "--xla_force_host_platform_device_count=4",
        "JAX_PLATFORMS": "cpu",
        "PYTHONPATH": os.getcwd(),
    }
    out = tmp_path / "bad"
    from tests.pipeline_helpers import TINY

    bad = [a if a != "2" or TINY[i - 1] != "--seeds" else "3" for i, a in enumerate(TINY)] + ["--out", str(out)]
    proc = subprocess.run([sys.executable, "-c", SCRIPT, *bad], env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    assert r["buffer_devices"] == 4 and "seed" in r["buffer_spec"] and r["block"][0] == 1
    assert r["one_devices"] == 1
    assert r["steps"] == [0, 384, 768]
    assert r["success4"] == r["success1"]
    import numpy as np

    np.testing.assert_allclose(r["ret4"], r["ret1"], rtol=1e-4, atol=1e-4)
    # 3 seeds on 4 devices: one line, exit 2, nothing written
    assert r["status"] == 2
    lines = r["stderr"].strip().splitlines()
    assert len(lines) == 1 and "3 seeds" in lines[0] and "4 devices" in lines[0], r["stderr"]
    assert not out.exists()


SCALING = textwrap.dedent("""
    import json, sys
    import jax, jax.numpy as jnp
    from jax.sharding import PartitionSpec as P
    from benchmarks import scaling
    from rdrl_jax import sharding

    # The collective counter sees a real cross-device op (so its 0 below is a measurement, not a blind spot).
    mesh = sharding.seed_mesh()
    psum = jax.jit(jax.shard_map(lambda x: jax.lax.psum(x, "seed"), mesh=mesh, in_specs=P("seed"), out_specs=P()))
    seen = scaling.count_collectives(psum.lower(jnp.arange(8.0)).compile().as_text())
    out = sys.argv[1]
    tiny = dict(num_envs=8, batch_size=32, hidden=(16, 16), learning_starts=96, buffer_capacity=2000,
                eval_envs=4, eval_steps=20)
    recs = scaling.run("PointReach", "panda", "none-none-none-none", 2, [2], 1, 1, out=out, **tiny)
    errors = []
    for lanes, bad in ((4, [3]), (8, [8])):  # 4 lanes over 3 devices; more devices than visible
        try:
            scaling.run("PointReach", "panda", "none-none-none-none", lanes, bad, 1, 1, out=None, **tiny)
        except ValueError as e:
            errors.append(str(e))
    print(json.dumps({"psum": seen, "records": recs, "errors": errors}))
""")


def test_scaling_benchmark_records_every_device_count(tmp_path):
    """``benchmarks.scaling`` on 4 forced host devices: one record per configuration, appended to the file as
    measured, rates and efficiencies consistent, no collectives in the sharded chunk, clear errors."""
    env = {
        **os.environ,
        **enable_compile_cache(),
        "XLA_FLAGS": "--xla_force_host_platform_device_count=4",
        "JAX_PLATFORMS": "cpu",
        "PYTHONPATH": os.getcwd(),
    }
    out = tmp_path / "scaling.json"
    proc = subprocess.run(
        [sys.executable, "-c", SCALING, str(out)], env=env, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    assert r["psum"] == {"all-reduce": 1}
    recs = r["records"]
    assert json.loads(out.read_text()) == recs
    # 1 device (added even when not asked), the same-load baseline (1 lane on one device), then 2 devices
    assert [(x["role"], x["devices"], x["lanes"]) for x in recs] == [
        ("group", 1, 2),
        ("same-load baseline", 1, 1),
        ("group", 2, 2),
    ]
    one = recs[0]["seed_updates_per_s"]
    for x in recs:
        assert x["collectives"] == {} and x["metrics_finite"]
        assert len(x["device_names"]) == x["devices"] and x["lanes_per_device"] * x["devices"] == x["lanes"]
        assert abs(x["seed_updates_per_s_per_device"] * x["devices"] - x["seed_updates_per_s"]) < 0.2
        assert x["env_steps_per_s"] > 0 and x["seed_updates_per_s"] > 0
    groups = {x["devices"]: x for x in recs if x["role"] == "group"}
    base = {x["lanes"]: x["seed_updates_per_s"] for x in recs if x["role"] == "same-load baseline"}
    assert groups[1]["efficiency"] == 1.0
    for d, per in ((2, 1),):
        assert abs(groups[d]["efficiency"] - groups[d]["seed_updates_per_s"] / (d * one)) < 1e-3
        assert abs(groups[d]["efficiency_same_load"] - groups[d]["seed_updates_per_s"] / (d * base[per])) < 1e-3
    assert "do not divide over 3 devices" in r["errors"][0] and "only 4 device(s) visible" in r["errors"][1]
