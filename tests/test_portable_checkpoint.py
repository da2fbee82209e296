"""Portable checkpoint exports (``rdrl_jax.portable``, ``rdrl checkpoint``): a run's state in a few small files
that give back the same bits, and a seed part stopped on one machine, exported, imported into another runs
directory and continued files the same table as a part that never stopped."""

import json

import jax
import jax.numpy as jnp
import ml_dtypes
import numpy as np
import pandas as pd
import pytest

from experiments import arm as arm_cli
from experiments import checkpoint as ckpt_cli
from experiments import execute, run_transfer, study
from experiments.errors import CliError, RunStopped
from rdrl_jax import portable, replay
from rdrl_jax.checkpoint import CheckpointDir, restore_tree, save_tree
from rdrl_jax.driver import _saved_shapes, _signature
from tests.test_study import SAC, TOY_ARGS
from tests.test_study import write_study as study_file

T, D, A = 5, 3, 2


def _episodes(rng, e):
    return (
        jnp.asarray(rng.normal(size=(e, T + 1, D)), jnp.float32),
        jnp.asarray(rng.normal(size=(e, T, A)), jnp.float32),
        jnp.asarray(rng.normal(size=(e, T)), jnp.float32),
    )


def _ring(rng, commits, rows=6, e=4):
    buf = replay.init_buffer(rows * T, T, D, A)
    for _ in range(commits):
        buf = replay.add_episodes(buf, *_episodes(rng, e), gamma=0.9)
    return buf


def _tree():
    """Two lanes of a ring (one partly filled, one wrapped: insert 2 of 6 rows), plus the leaves a run state
    has: typed-key data, bools, counters, empty subtrees, a zero-size placeholder, -0.0 and NaN, bfloat16."""
    rng = np.random.default_rng(0)
    lanes = [_ring(rng, 1), _ring(rng, 2)]  # 4 of 6 rows; 8 episodes into 6 rows: wrapped, insert 2
    buf = jax.tree.map(lambda *x: np.stack(x), *lanes)
    assert buf.count.tolist() == [4, 6] and buf.insert.tolist() == [4, 2]
    odd = np.array([0.0, -0.0, np.nan, 1.5, -2.0, 65504.0], np.float32)
    return {
        "seeds": {
            "buffer": {k: np.asarray(getattr(buf, k)) for k in portable.BUFFER_FIELDS},
            "offline": None,
            "extras": None,
            "key": np.asarray(jax.random.key_data(jax.random.split(jax.random.key(1), 2))),
            "diverged": np.array([False, True]),
            "opt": [{"count": np.array([7, 7], np.int32), "mu": odd}, None, []],
            "act": np.zeros((1,), np.float32),
            "same": np.stack([odd, odd]),
            "bf16": np.array([1.25, -3.0], ml_dtypes.bfloat16),
            "big": np.array([2**40], np.int64),
        },
        "evals": np.int32(3),
        "success": np.array([[0.0, 0.5, np.nan]], np.float32),
    }


def _leaves(tree):
    return jax.tree_util.tree_flatten_with_path(tree)[0]


def _bitwise_equal(a, b):
    la, lb = _leaves(a), _leaves(b)
    assert [p for p, _ in la] == [p for p, _ in lb]
    for (path, x), (_, y) in zip(la, lb):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape, path
        assert x.tobytes() == y.tobytes(), path


def test_an_export_gives_back_every_bit_and_a_buffer_samples_the_same_slices(tmp_path):
    tree = _tree()
    manifest = portable.write(tree, tmp_path / "ex", {"note": "x"}, part_bytes=200)
    assert len(manifest["parts"]) > 1 and all(p["bytes"] <= 200 for p in manifest["parts"])
    assert manifest["buffers"]["seeds/buffer"] == {"rows": 6, "kept": 6, "count": [4, 6], "insert": [4, 2]}
    back, m = portable.read(tmp_path / "ex")
    assert m["meta"] == {"note": "x"}
    _bitwise_equal(tree, back)
    assert back["seeds"]["offline"] is None and back["seeds"]["opt"][1] is None and back["seeds"]["opt"][2] == []
    by = {e["dtype"] + str(e["shape"]): e for e in m["leaves"]}
    assert by["int32[2]"]["stored_dtype"] == "uint8" and by["float32[2, 6]"]["same_lanes"]
    assert by["int64[1]"]["stored_dtype"] == "int64"  # 2**40 needs its 8 bytes
    # only the partly filled lane: rows 4 and 5 were never written, so they go
    one = jax.tree.map(lambda x: x[:1], tree["seeds"]["buffer"])
    manifest = portable.write({"buffer": one}, tmp_path / "one")
    assert manifest["buffers"]["buffer"]["kept"] == 4
    back, _ = portable.read(tmp_path / "one")
    _bitwise_equal({"buffer": one}, back)
    for lane in range(2):
        bufs = [
            replay.EpisodeBuffer(**{k: jnp.asarray(v[lane]) for k, v in b.items()})
            for b in (tree["seeds"]["buffer"], portable.read(tmp_path / "ex")[0]["seeds"]["buffer"])
        ]
        s0, s1 = (replay.sample_slices(b, jax.random.key(5), 32, 2) for b in bufs)
        _bitwise_equal(s0, s1)


def test_a_damaged_or_short_export_is_refused(tmp_path):
    portable.write(_tree(), tmp_path / "ex", part_bytes=300)
    part = tmp_path / "ex" / "data-001.bin"
    data = bytearray(part.read_bytes())
    data[3] ^= 1
    part.write_bytes(bytes(data))
    with pytest.raises(portable.PortableError, match="data-001.bin is corrupt"):
        portable.read(tmp_path / "ex")
    part.write_bytes(bytes(data[:-1]))
    with pytest.raises(portable.PortableError, match="a copy cut short"):
        portable.read(tmp_path / "ex")
    with pytest.raises(portable.PortableError, match="does not fit: .* over the limit of 0.0 MiB"):
        portable.write(_tree(), tmp_path / "big", max_bytes=10)
    assert not (tmp_path / "big").exists()
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "x.txt").write_text("x")
    with pytest.raises(portable.PortableError, match="neither empty nor an earlier export"):
        portable.write(_tree(), tmp_path / "other")


def test_an_imported_tree_is_stored_as_the_same_checkpoint(tmp_path):
    tree = _tree()
    del tree["seeds"]["bf16"]  # (orbax stores bfloat16 too; kept out to keep this test to the run's dtypes)
    save_tree(tmp_path / "a", tree)
    portable.write(restore_tree(tmp_path / "a"), tmp_path / "ex")
    save_tree(tmp_path / "b", portable.read(tmp_path / "ex")[0])
    assert _signature(_saved_shapes(tmp_path / "a")) == _signature(_saved_shapes(tmp_path / "b"))
    _bitwise_equal(restore_tree(tmp_path / "a"), restore_tree(tmp_path / "b"))


# --- a seed part stopped on one machine and continued on another ----------------------------------------

# 8 training envs, so that an episode commit (8 rows of 50 steps) lands every 400 env steps, and a ring of 20
# rows: at the stop (1,024) 16 rows are filled and 4 were never written; the commit at 1,200 wraps it.
RING_ARGS = TOY_ARGS + ["--num-envs", "8", "--buffer-capacity", "1000"]


def _stop_at(step):
    """A ``--time-limit`` that stops after the first checkpointed evaluation at or past ``step``."""

    def factory(on_eval, t0, limit_s, total):
        def call(record):
            on_eval(record)
            if record.checkpointed and step <= record.env_step < total:
                raise RunStopped(f"stopped at env step {record.env_step}", record.env_step, total)

        return call

    return factory


@pytest.fixture
def compile_cache(tmp_path):
    """A persistent compilation cache for this test only: its three runs build the same programs, compiled once
    (a cached executable is the one the compiler would build); the process's own setting comes back after."""
    from jax.experimental.compilation_cache import compilation_cache

    names = ("jax_compilation_cache_dir", "jax_persistent_cache_min_compile_time_secs")
    before = {n: getattr(jax.config, n) for n in names}
    arm_cli.use_compile_cache(tmp_path / "jax_cache", min_compile_s=0.0)
    yield
    for n, v in before.items():
        jax.config.update(n, v)
    compilation_cache.reset_cache()


def test_a_part_continued_from_an_export_on_another_machine_files_the_uninterrupted_table(
    tmp_path, monkeypatch, compile_cache
):
    s = study.load_study(study_file(tmp_path, steps=1500, train_args=RING_ARGS))
    (a,) = s.arms()
    part = a.part(1)
    first, second, whole = (tmp_path / name for name in ("machine_a", "machine_b", "whole"))
    precision = jax.default_matmul_precision(s.matmul_precision)  # what rdrl arm sets for the study
    with precision, monkeypatch.context() as m:
        m.setattr(execute, "stop_at_time_limit", _stop_at(1000))
        with pytest.raises(RunStopped):
            arm_cli.run_arm(part, s, first / "runs", first / "results", time_limit=60)
    src = study.run_dir(part, first / "runs")
    manifest = run_transfer.export_run(src, tmp_path / "export")
    assert manifest["meta"]["checkpoint"]["step"] == 1024
    assert manifest["buffers"]["seeds/buffer"] == {"rows": 20, "kept": 16, "count": [16], "insert": [16]}
    argv = [
        "--study",
        str(s.path),
        "--runs",
        str(second / "runs"),
        "--ledger",
        str(second / "results"),
        "--compile-cache",
        "off",
    ]
    # a checkpoint of another run (seed 1's, for seed 0) is refused before anything is written
    with pytest.raises(CliError, match=r"is from a different run \(seed_index: 1 there, 0 now\)"):
        arm_cli.main([*argv, "--variant", SAC, "--seed-index", "0", "--from-checkpoint", str(tmp_path / "export")])
    assert not any(study.run_dir(a.part(0), second / "runs").glob("*"))
    # --next picks the part the export came from
    assert arm_cli.main([*argv, "--next", "--from-checkpoint", str(tmp_path / "export")]) == 0
    with precision:
        arm_cli.run_arm(part, s, whole / "runs", whole / "results")
    tables = [study.arm_paths(part, x / "results")[0].read_text() for x in (second, whole)]
    assert tables[0] == tables[1]  # bit for bit: every float of every evaluation
    assert len(pd.read_csv(study.arm_paths(part, whole / "results")[0])) == 4
    continued, uninterrupted = (study.read_record(part, x / "results") for x in (second, whole))
    for key in ("auc_success_per_seed", "final_success", "arm"):
        assert continued[key] == uninterrupted[key], key
    assert continued["stretches"] == 2 and uninterrupted["stretches"] == 1  # machine A's stretch is counted
    steps = [
        json.loads(line)["from_step"]
        for line in (study.run_dir(part, second / "runs") / "stretches.jsonl").read_text().splitlines()
    ]
    assert steps == [0, 1024]


def test_an_export_of_a_mostly_empty_buffer_is_small_and_another_runs_directory_is_refused(tmp_path, capsys):
    s = study.load_study(study_file(tmp_path, steps=1500))  # PointReach's ring: 100,000 transitions, 2,000 rows
    (a,) = s.arms()
    runs = tmp_path / "runs"
    with pytest.raises(RunStopped):
        arm_cli.run_arm(a.part(1), s, runs, tmp_path / "results", time_limit=1e-4)  # stops at its first checkpoint
    src = study.run_dir(a.part(1), runs)
    out = tmp_path / "export"
    assert ckpt_cli.main(["export", "--study", str(s.path), "--runs", str(runs), str(out)]) == 0
    said = capsys.readouterr().out
    assert f"exported {src} at env step 0" in said and "seeds/buffer: 0 of 2000 rows" in said
    manifest = portable.read_manifest(out)
    exported = sum(p.stat().st_size for p in out.iterdir())
    orbax = sum(p.stat().st_size for p in (src / "checkpoints").rglob("*") if p.is_file())
    assert manifest["sizes"]["state_bytes"] > 3_000_000  # the ring's 2,000 rows, as the state holds them
    # orbax's zstd keeps the never-written rows small on disk too; what it adds is a dozen metadata files
    # (for a filled ring the two are within 10 %: rdrl_jax.portable's docstring)
    assert exported < manifest["sizes"]["state_bytes"] / 50 and exported < orbax / 2
    assert len(list(out.iterdir())) == 2  # manifest.json and data-000.bin
    # into the directory of another run (seed 0's part): refused in one line, nothing changed there
    other = study.run_dir(a.part(0), runs)
    with pytest.raises(RunStopped):
        arm_cli.run_arm(a.part(0), s, runs, tmp_path / "results", time_limit=1e-4)
    before = (other / "run.json").read_text()
    with pytest.raises(CliError, match=r"holds another run \(seed_index: 0 there, 1 in"):
        ckpt_cli.main(["import", str(out), str(other)])
    assert (other / "run.json").read_text() == before
    # into its own directory, already at that step: nothing to do; into a fresh one: the same checkpoint
    assert ckpt_cli.main(["import", str(out), str(src)]) == 0
    assert "nothing imported" in capsys.readouterr().out
    fresh = tmp_path / "fresh"
    assert ckpt_cli.main(["import", str(out), str(fresh)]) == 0
    assert json.loads((fresh / "run.json").read_text()) == json.loads((src / "run.json").read_text())
    _bitwise_equal(CheckpointDir(src / "checkpoints").restore(), CheckpointDir(fresh / "checkpoints").restore())
