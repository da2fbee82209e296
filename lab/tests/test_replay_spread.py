"""lab.validation.replay_spread: MJX's perturbed demo replays against ManiSkill's, demo by demo."""

import json

import numpy as np
import pytest

from lab.validation import replay_spread as rs


def test_identical_sides_have_no_gap_and_nothing_lost():
    runs = np.random.default_rng(0).random((6, 24)) < 0.7
    r = rs.compare(runs, runs)
    assert r["gap"] == 0.0 and r["gap_90ci"] == [0.0, 0.0]
    assert r["lost"] == [] and r["gained"] == []
    assert r["maniskill_counts"] == r["mjx_counts"] == runs.sum(1).tolist()


def test_a_demo_physx_keeps_and_mjx_loses_is_reported_with_the_gap():
    ms = np.ones((8, 10), bool)
    mjx = np.ones((4, 10), bool)
    mjx[:, 3] = False  # MJX always loses demo 3
    mjx[0, 5] = False  # one unlucky MJX replay of demo 5: noise, not a loss
    ms[:, 7] = False
    mjx[3, 7] = False  # demo 7: PhysX never, MJX 3 of 4
    r = rs.compare(ms, mjx)
    assert r["lost"] == [3] and r["gained"] == [7]
    assert r["maniskill_rate"] == pytest.approx(0.9)
    assert r["mjx_rate"] == pytest.approx((7 + 0.75 + 0.75) / 10)
    assert r["gap"] == pytest.approx(r["mjx_rate"] - r["maniskill_rate"])
    lo, hi = r["gap_90ci"]
    assert lo <= r["gap"] <= hi and lo < hi


def test_compare_rejects_mismatched_or_empty_inputs():
    with pytest.raises(ValueError, match="same demos"):
        rs.compare(np.ones((3, 24)), np.ones((3, 23)))
    with pytest.raises(ValueError, match="same demos"):
        rs.compare(np.ones((0, 24)), np.ones((3, 24)))


def test_load_reads_both_tools_files_and_drops_the_unperturbed_replay(tmp_path):
    ms = {
        "task": "PushCube",
        "replays": [
            {"seed": None, "success_end": [True, True]},
            {"seed": 0, "success_end": [True, False]},
            {"seed": 1, "success_end": [False, False]},
        ],
    }
    mjx = {
        "task": "PushCube",
        "perturbed": True,
        "replays": [{"success_final_per_demo": [False, True]}, {"success_final_per_demo": [True, True]}],
    }
    (tmp_path / "ms.json").write_text(json.dumps(ms))
    (tmp_path / "mjx.json").write_text(json.dumps(mjx))
    assert rs.load(tmp_path / "ms.json").tolist() == [[True, False], [False, False]]
    assert rs.load(tmp_path / "ms.json", perturbed_only=False).shape == (3, 2)
    assert rs.load(tmp_path / "mjx.json").tolist() == [[False, True], [True, True]]
    (tmp_path / "plain.json").write_text(json.dumps({"perturbed": False, "replays": mjx["replays"]}))
    with pytest.raises(ValueError, match="no perturbed replays"):
        rs.load(tmp_path / "plain.json")


def test_main_pools_several_mjx_files(tmp_path, capsys):
    ms = {"replays": [{"seed": None, "success_end": [True] * 3}, {"seed": 0, "success_end": [True, True, False]}]}
    (tmp_path / "ms.json").write_text(json.dumps(ms))
    for i, row in enumerate(([True, False, False], [False, False, True])):
        (tmp_path / f"mjx{i}.json").write_text(
            json.dumps({"perturbed": True, "replays": [{"success_final_per_demo": row}]})
        )
    rs.main([str(tmp_path / "ms.json"), str(tmp_path / "mjx0.json"), str(tmp_path / "mjx1.json")])
    out = capsys.readouterr().out
    assert "ManiSkill [2], MJX [1, 1]" in out and "lost by MJX (PhysX >= 0.75, MJX <= 0.25): [1]" in out
