"""Refactors change no number: fixed-seed CPU runs of three variants through ``rdrl train`` on PointReach give
the curves recorded in ``tests/golden/pointreach_curves.json``, bit for bit.

The variants touch every layer a refactor moves: plain SAC, strategy A + B (``demos-prefill-bc-none``: demos
ring, 5 critics at UTD 5, BC pretraining) and strategy C (``none-none-none-cheq``: the BC prior, the mixer's
augmented observation and bootstrap). A deliberate change of the numbers re-records the file:

    RDRL_RECORD_GOLDEN=1 python -m pytest tests/test_golden_curves.py -m slow

and says why in its commit. The test is in the slow tier (about 3 minutes on 2 cores): run it before and after
every refactor. It also runs the prefill variant a second time with its pretraining loaded from the pretraining
store the first run filled (``--pretrain-store``), which must give the same curves.

Floats are only comparable bit for bit on the same CPU, vector instruction set and XLA (the project's determinism
promise; XLA:CPU compiles for the host's widest vector set, and an AMD EPYC with AVX2 and an Intel Xeon differ
in the seventh digit here), so the file keeps one record per (jax, CPU, instruction set). On a host without its
own record the test skips and says so: record one with the command above on the commit *before* a refactor,
then run the test after it.
"""

from __future__ import annotations

import csv
import json
import os
import pathlib

import jax
import pytest

import envs
from envs.validation.host import host_info
from experiments.cli import main
from rdrl_jax import data
from tests.pipeline_helpers import TINY, enable_compile_cache
from tests.test_variants import expert_dataset

GOLDEN = pathlib.Path(__file__).parent / "golden" / "pointreach_curves.json"
VARIANTS = ("none-none-none-none", "demos-prefill-bc-none", "none-none-none-cheq")
FLAGS = [
    "--steps",
    "768",
    "--pretrain-steps",
    "32",
    "--prior-steps",
    "32",
    "--no-tensorboard",
    "--checkpoint-every",
    "0",
]
# (FLAGS come after TINY: their --steps wins.)
RECORD = os.environ.get("RDRL_RECORD_GOLDEN") == "1"


def this_host() -> dict:
    h = host_info()
    return {"jax": jax.__version__, "cpu": h["cpu"], "isa": h["isa"]}


def record_for(records: list, host: dict) -> dict | None:
    """The record made on ``host``'s jax, CPU and instruction set (a record without its set matches any)."""
    for r in records:
        if r["jax"] == host["jax"] and r["cpu"] == host["cpu"] and r["isa"] in (host["isa"], "unrecorded"):
            return r
    return None


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    env = envs.make("PointReach")
    path = tmp_path_factory.mktemp("golden") / "demos.h5"
    data.write_h5(path, data.from_buffer(expert_dataset(env, jax.random.key(11), episodes=12)))
    return path


def curves(out: pathlib.Path) -> dict:
    """{seed: {"env_step": [...], "eval_return": [...], "eval_success": [...]}} from the run's tidy table."""
    by_seed: dict = {}
    with open(out / "curves.csv") as f:
        for row in csv.DictReader(f):
            lane = by_seed.setdefault(row["seed"], {"env_step": [], "eval_return": [], "eval_success": []})
            lane["env_step"].append(int(row["env_step"]))
            lane["eval_return"].append(float(row["eval_return"]))  # repr of a float round-trips exactly
            lane["eval_success"].append(float(row["eval_success"]))
    return by_seed


def run_one(v, out, demos, store) -> dict:
    args = ["train", *TINY, *FLAGS, "--variant", v, "--out", str(out)]
    if v != "none-none-none-none":
        args += ["--demos", str(demos), "--pretrain-store", str(store)]
    assert main(args) == 0
    return curves(out)


def run_all(tmp_path, demos) -> dict:
    """Every variant once; their pretrainings go to a store under ``tmp_path``."""
    enable_compile_cache()
    return {v: run_one(v, tmp_path / v, demos, tmp_path / "store") for v in VARIANTS}


@pytest.mark.slow
def test_curves_are_bit_identical_to_the_recorded_ones(tmp_path, demos, capsys):
    golden = json.loads(GOLDEN.read_text())
    host = this_host()
    want = record_for(golden["records"], host)
    if want is None and not RECORD:
        made = "; ".join(f"jax {r['jax']} on {r['cpu']} ({r['isa']})" for r in golden["records"])
        pytest.skip(
            f"no golden curves for jax {host['jax']} on {host['cpu']} ({host['isa']}); recorded: {made}. "
            "Record them with RDRL_RECORD_GOLDEN=1 on the commit before a refactor."
        )
    got = run_all(tmp_path, demos)
    # Again with its BC pretraining loaded from the store the first run filled: the same curves, bit for bit.
    capsys.readouterr()
    again = run_one("demos-prefill-bc-none", tmp_path / "again", demos, tmp_path / "store")
    assert "pretraining bc_gauss (32 steps, 2 seeds): loaded from the pretraining store" in capsys.readouterr().out
    assert again == got["demos-prefill-bc-none"]
    if RECORD:
        if golden["flags"] != TINY + FLAGS:  # other flags make other curves: every record is made again
            golden = {"flags": TINY + FLAGS, "records": []}
        others = [r for r in golden["records"] if r is not want]
        GOLDEN.write_text(
            json.dumps({"flags": TINY + FLAGS, "records": others + [{**host, "curves": got}]}, indent=1) + "\n"
        )
        pytest.skip(f"recorded {GOLDEN} for jax {host['jax']} on {host['cpu']} ({host['isa']})")
    assert golden["flags"] == TINY + FLAGS, "the recorded curves used other flags: re-record them"
    where = f"(recorded with jax {want['jax']} on {want['cpu']} ({want['isa']}))"
    for v in VARIANTS:
        assert set(got[v]) == set(want["curves"][v]), v
        for seed, lane in want["curves"][v].items():
            assert got[v][seed]["env_step"] == lane["env_step"], (v, seed)
            # Exact: a refactor that only moves code computes the same floats in the same order.
            assert got[v][seed]["eval_return"] == lane["eval_return"], (v, seed, where)
            assert got[v][seed]["eval_success"] == lane["eval_success"], (v, seed, where)
    # The curves are not degenerate: learning moved the return, so a comparison of them can fail.
    sac = [r for lane in want["curves"]["none-none-none-none"].values() for r in lane["eval_return"]]
    assert len(set(sac)) > 2


def test_golden_records_are_keyed_by_host():
    """The record lookup: same jax, CPU and instruction set (or a record that did not note its set), else none."""
    records = [{"jax": "1", "cpu": "A", "isa": "avx2"}, {"jax": "1", "cpu": "B", "isa": "unrecorded"}]
    assert record_for(records, {"jax": "1", "cpu": "A", "isa": "avx2"}) is records[0]
    assert record_for(records, {"jax": "1", "cpu": "A", "isa": "avx512f"}) is None
    assert record_for(records, {"jax": "2", "cpu": "A", "isa": "avx2"}) is None
    assert record_for(records, {"jax": "1", "cpu": "B", "isa": "avx512f"}) is records[1]
    golden = json.loads(GOLDEN.read_text())
    assert golden["flags"] == TINY + FLAGS and golden["records"], "the committed file has records for these flags"
    assert all(
        set(r) == {"jax", "cpu", "isa", "curves"} and set(r["curves"]) == set(VARIANTS) for r in golden["records"]
    )
