"""``rdrl arm --group``: a study's missing arms that share a program run as one stacked job, stop and resume like an
arm, and are filed one by one with the seeds they would get alone."""

import json

import jax
import pandas as pd
import pytest

import envs
from experiments import arm as arm_cli
from experiments import arm_group, study
from experiments.errors import CliError, RunStopped
from experiments.execute import device_mesh
from rdrl_jax import data
from rdrl_jax.sharding import usable_devices
from tests.test_study import SAC, TOY_ARGS, write_study
from tests.test_variants import expert_dataset

BC = "none-none-bc-none"


def test_usable_devices_is_the_largest_divisor_that_fits():
    assert usable_devices(6, 8) == 6
    assert usable_devices(24, 8) == 8
    assert usable_devices(9, 8) == 3
    assert usable_devices(7, 4) == 1
    assert usable_devices(4, 1) == 1


def test_device_mesh_takes_the_first_n_devices_or_says_why_not():
    assert device_mesh(2, 1).devices.size == 1
    with pytest.raises(CliError, match=f"--devices 2: {len(jax.devices())} device"):
        device_mesh(2, len(jax.devices()) + 1)


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("group") / "demos.h5"
    data.write_h5(path, data.from_buffer(expert_dataset(envs.make("PointReach"), jax.random.key(3), episodes=6)))
    return path


def test_group_runs_stops_resumes_and_files_each_arm(tmp_path, demo_file, capsys):
    path = write_study(
        tmp_path,
        variants=[SAC, "none-none-none-ibrl", BC],
        demos=str(demo_file),
        train_args=[*TOY_ARGS, "--pretrain-steps", "20", "--prior-steps", "20"],
    )
    s = study.load_study(path)
    runs, ledger = tmp_path / "runs", tmp_path / "results"
    sac, ibrl, bc = s.arms()
    group = arm_group.group_of(sac, s.arms(), s)
    assert group == [sac, bc]  # BC pretraining is data: SAC's program; IBRL (a mixer) is not
    with pytest.raises(RunStopped):
        arm_group.run_group(group, s, runs, ledger, time_limit=1e-4)
    assert study.read_record(sac, ledger) is None and study.read_record(bc, ledger) is None
    printed = capsys.readouterr().out
    assert "group of 2 arms, 4 lanes over 1 of 1 device(s)" in printed
    assert "pretraining bc_gauss: 20 of 20 gradient steps" in printed  # long pretraining reports its progress
    stored = [p for p in (runs / "pretrained").iterdir() if p.is_dir() and not p.name.startswith(".")]
    assert len(stored) == 1  # the group's BC pretraining went to the machine's store, for the arms after it
    assert json.loads((stored[0] / "meta.json").read_text())["fingerprint"]["method"] == "bc_gauss"
    base = ["--study", str(path), "--runs", str(runs), "--ledger", str(ledger), "--group"]
    assert arm_cli.main([*base, "--next"]) == 0  # resumes the stopped group and files both arms
    for a in (sac, bc):
        record = study.read_record(a, ledger)
        assert record is not None and record["group"] == [SAC, BC] and record["group_lanes"] == 4
        assert record["stretches"] == 2 and record["group_devices"] == 1 and len(record["auc_success_per_seed"]) == 2
        assert record["command"][-4:] == ["--variant", a.variant, "--setting", a.setting]
        df = pd.read_csv(study.arm_paths(a, ledger)[0])
        assert set(df.variant) == {a.variant} and sorted(df.seed.unique()) == [0, 1] and df.env_step.max() >= 1000
    assert study.read_record(ibrl, ledger) is None
    _, out = arm_group.group_dirs(group, runs)
    full = pd.read_csv(out / "curves.csv")
    for a in (sac, bc):  # the filed table is exactly the arm's rows of the group's table
        mine = full[full.variant == a.variant].reset_index(drop=True)
        pd.testing.assert_frame_equal(pd.read_csv(study.arm_paths(a, ledger)[0]), mine)
    summary = json.loads((out / "arms" / BC / "summary.json").read_text())
    assert summary["variants"] == [BC] and summary["seeds"] == 2
    # the next group is IBRL alone
    assert arm_group.group_of(ibrl, study.status(s, ledger)[2], s) == [ibrl]


def test_claims_are_exclusive_released_and_taken_over_from_dead_processes(tmp_path):
    import socket
    import subprocess
    import sys

    out = tmp_path / "g"
    assert arm_group.try_claim(out) and not arm_group.try_claim(out)  # held by a live process (this one)
    arm_group.release(out)
    assert not (out / arm_group.CLAIM).exists() and arm_group.try_claim(out)
    arm_group.release(out)
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    for host, pid, free in ((socket.gethostname(), int(dead.stdout), True), ("elsewhere", 1, False)):
        (out / arm_group.CLAIM).write_text(json.dumps({"host": host, "pid": pid}))
        assert arm_group.try_claim(out) is free
        arm_group.release(out)  # only this process's own claim goes
        assert (out / arm_group.CLAIM).exists() is not free
    (out / arm_group.CLAIM).write_text("{half a file")
    assert arm_group.try_claim(out)


def test_workers_take_the_first_unclaimed_group(tmp_path):
    s = study.load_study(write_study(tmp_path, variants=[SAC, "none-none-none-ibrl", BC], demos="demos/x.h5"))
    runs = tmp_path / "runs"
    sac, ibrl, bc = s.arms()
    first = arm_group.next_unclaimed(s, s.arms(), s.arms(), runs)
    assert first == [sac, bc]  # claimed by this process now
    assert arm_group.next_unclaimed(s, s.arms(), s.arms(), runs) == [ibrl]
    assert arm_group.next_unclaimed(s, s.arms(), s.arms(), runs) is None
