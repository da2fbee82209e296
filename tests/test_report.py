"""The report on a synthetic results directory: every file appears, PNGs are real images, bad input exits 2."""

import pathlib

import matplotlib.image
import numpy as np
import pandas as pd

from experiments import report as R
from rdrl_jax.variant_names import SAC, all_variants

FILES = ["sei_single.png", "sei_top10_AB.png", "sei_top10_AC.png", "sei_top10_BC.png", "sei_top10_ABC.png",
         "sei_best.png", "impact_box.png", "impact_difficulty.png", "sei_ranking.png", "learning_curves.png",
         "report.md"]


def synthetic(root: pathlib.Path, n_variants: int = 40) -> pathlib.Path:
    """Logistic success curves whose speed depends on the variant; a few gaps and one diverged run."""
    rng = np.random.default_rng(0)
    steps = np.arange(0, 50_001, 5_000)
    variants = [v.name for v in all_variants()][::119 // n_variants][:n_variants]
    settings = [("PickCube", "panda", 1.0), ("PushCube", "xarm6", 0.6), ("StackCube", "panda", 0.3)]
    for task, robot, ease in settings:
        rows = []
        for i, v in enumerate(variants):
            if task == "StackCube" and i % 7 == 3:
                continue  # missing from one setting
            speed = ease * (0.5 + rng.uniform(0, 1.5)) * (0.5 if v == SAC else 1.0)
            for seed in range(3):
                mid = 30_000 / speed + rng.normal(0, 2_000)
                succ = np.clip(1 / (1 + np.exp(-(steps - mid) / 4_000)) + rng.normal(0, 0.03, len(steps)), 0, 1)
                div = (v == variants[5]) and seed == 2 and task == "PickCube"
                rows += [(v, task, robot, seed, s, y, 10 * y, div and s == 40_000) for s, y in zip(steps, succ)]
        d = root / task / robot
        d.mkdir(parents=True)
        pd.DataFrame(rows, columns=list(R.M.COLUMNS)).to_csv(d / "results.csv", index=False)
    return root


def check_png(path: pathlib.Path):
    img = matplotlib.image.imread(path)
    assert img.shape[0] >= 300 and img.shape[1] >= 300, (path.name, img.shape)
    rgb = img[..., :3].reshape(-1, 3)
    assert rgb.std() > 0.02, f"{path.name} looks blank"
    assert len(np.unique(rgb.round(2), axis=0)) > 3, f"{path.name} has almost no colours"


def test_report_writes_every_file(tmp_path, capsys):
    root = synthetic(tmp_path / "results")
    out = tmp_path / "out"
    R.report([root], out)
    assert "warning: excluding 1 diverged run(s)" in capsys.readouterr().err
    for f in FILES:
        assert (out / f).is_file(), f
        if f.endswith(".png"):
            check_png(out / f)
    md = (out / "report.md").read_text()
    assert "1 diverged run(s) excluded" in md
    assert "Missing settings" in md and "PickCube/xarm6" in md  # a setting with no results is listed
    assert "Present variants missing from a setting" in md and "StackCube/panda:" in md
    assert "Variants with no results (79 of 119)" in md
    assert "| none-none-none-none | SAC | 0.000 |" in md
    for section in ("Top ten A+B", "Best of each", "Per-component impact", "Difficulty", "Learning curves"):
        assert section in md


def test_main_partial_results_and_chosen_curves(tmp_path, capsys):
    root = synthetic(tmp_path / "results", n_variants=6)
    csv = sorted(root.rglob("*.csv"))[0]
    out = tmp_path / "out"
    rc = R.main([str(csv), "--out", str(out), "--curves", SAC, "demos-prefill-bc-none"])
    assert rc == 0
    for f in FILES:
        assert (out / f).is_file(), f
    check_png(out / "sei_top10_ABC.png")  # no A+B+C results: a "no data" picture, still an image
    assert "without results: demos-prefill-bc-none" in (out / "report.md").read_text()


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    assert R.main([str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no CSV files found" in err
    pd.DataFrame({"variant": [SAC], "task": ["PickCube"]}).to_csv(tmp_path / "bad.csv", index=False)
    assert R.main([str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "bad.csv" in err and "lacks column" in err and "env_step" in err
    assert R.main([str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2


def test_report_notes_sac_zero_and_settings_without_sac(tmp_path, capsys):
    steps = [0, 5, 10]
    rows = [(SAC, "PickCube", "panda", 0, s, 0.0, 0.0, False) for s in steps]
    rows += [("demos-prefill-bc-none", t, "panda", 0, s, 0.5, 0.0, "False") for t in ("PickCube", "PushCube")
             for s in steps]
    pd.DataFrame(rows, columns=list(R.M.COLUMNS)).to_csv(tmp_path / "r.csv", index=False)
    assert R.main([str(tmp_path / "r.csv"), "--out", str(tmp_path / "o")]) == 0
    md = (tmp_path / "o" / "report.md").read_text()
    assert "SAC's AUC is 0 in PickCube/panda" in md
    assert "Settings without SAC runs (no SEI there): PushCube/panda" in md
    assert "no SAC" in capsys.readouterr().err
