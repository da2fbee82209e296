"""The report on a synthetic results directory: every file appears, PNGs are real images, bad input exits 2."""

import pathlib

import matplotlib.image
import numpy as np
import pandas as pd
import pytest

from experiments import report as R
from experiments import report_figures as F
from rdrl_jax.variants.names import SAC, all_variants

FILES = [
    "sei_single.png",
    "sei_top10_AB.png",
    "sei_top10_AC.png",
    "sei_top10_BC.png",
    "sei_top10_ABC.png",
    "sei_best.png",
    "impact_box.png",
    "impact_difficulty.png",
    "sei_ranking.png",
    "learning_curves.png",
    "report.md",
]


def synthetic(root: pathlib.Path, n_variants: int = 40) -> pathlib.Path:
    """Logistic success curves whose speed depends on the variant; a few gaps and one diverged run."""
    rng = np.random.default_rng(0)
    steps = np.arange(0, 50_001, 5_000)
    variants = [v.name for v in all_variants()][:: 119 // n_variants][:n_variants]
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
    md = (out / "report.md").read_text()
    # SAC, B, A+B and A+B+C variants in one setting: no A+C or B+C hybrids, no second setting for the trend
    # figure. Those figures are not drawn (no empty pictures); report.md names the runs that would fill them.
    not_drawn = {"sei_top10_AC.png", "sei_top10_BC.png", "impact_difficulty.png"}
    for f in FILES:
        assert (out / f).is_file() != (f in not_drawn), f
        if f in not_drawn:
            assert f"- `{f}` (" in md and "needs" in md, f
        elif f.endswith(".png"):
            check_png(out / f)
    assert "without results: demos-prefill-bc-none" in md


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
    rows += [
        ("demos-prefill-bc-none", t, "panda", 0, s, 0.5, 0.0, "False") for t in ("PickCube", "PushCube") for s in steps
    ]
    pd.DataFrame(rows, columns=list(R.M.COLUMNS)).to_csv(tmp_path / "r.csv", index=False)
    assert R.main([str(tmp_path / "r.csv"), "--out", str(tmp_path / "o")]) == 0
    md = (tmp_path / "o" / "report.md").read_text()
    assert "SAC's AUC is 0 in PickCube/panda" in md
    assert "Settings without SAC runs (no SEI there): PushCube/panda" in md
    assert "no SAC" in capsys.readouterr().err


# --- figures only where the data fills them; the self-contained HTML page ------------------------------------

PNGS = [f for f in FILES if f.endswith(".png")]


def sac_only(root: pathlib.Path) -> pathlib.Path:
    """What the quick start writes: plain SAC, 4 seeds, one setting (curves.csv of ``rdrl train``)."""
    rows = [
        (SAC, "PointReach", "panda", s, step, min(1.0, step / 10_000 * (0.8 + 0.1 * s)), step / 1e3, False)
        for s in range(4)
        for step in range(0, 12_001, 2_000)
    ]
    root.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(rows, columns=list(R.M.COLUMNS)).to_csv(root / "curves.csv", index=False)
    return root / "curves.csv"


def img_sources(page: str) -> list[str]:
    import re

    return re.findall(r'<img\b[^>]*\bsrc="([^"]*)"', page)


def test_sac_only_results_write_no_empty_figures(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "sei_ranking.png").write_bytes(b"stale")  # an earlier report's figure must not linger
    assert R.main([str(sac_only(tmp_path / "qs")), "--out", str(out)]) == 0
    assert "1 figure(s); 9 not drawn" in capsys.readouterr().out
    assert sorted(p.name for p in out.glob("*.png")) == ["learning_curves.png"]
    check_png(out / "learning_curves.png")
    md = (out / "report.md").read_text()
    assert "1 of 10 figures drawn: `learning_curves.png`" in md
    for f in PNGS:
        if f != "learning_curves.png":
            assert f"- `{f}` (" in md, f  # listed as not drawn, with the runs that would fill it
    assert "`sei_ranking.png` (Every variant ranked by SEI): needs SAC and at least one other variant" in md
    assert "`impact_box.png` (Per-component impact over settings): needs two variants that differ in one" in md
    assert "![Learning curves](learning_curves.png)" in md
    assert len(img_sources((out / "report.html").read_text())) == 1


def test_rich_results_write_every_figure_and_the_html_page_inlines_them(tmp_path, capsys):
    import base64

    out = tmp_path / "out"
    a = R.report([synthetic(tmp_path / "results")], out)
    written = sorted(p.name for p in out.glob("*.png"))
    assert written == sorted(PNGS) and all(a.figures[f].written for f in PNGS)
    for f in written:
        check_png(out / f)
    md = (out / "report.md").read_text()
    assert "10 of 10 figures drawn" in md and "Not drawn" not in md
    page = (out / "report.html").read_text()
    sources = img_sources(page)
    assert len(sources) == len(written)  # every figure written, inline, and nothing else
    inlined = {base64.b64decode(s.removeprefix("data:image/png;base64,")) for s in sources}
    assert inlined == {(out / f).read_bytes() for f in written}
    assert all(s.startswith("data:image/png;base64,") for s in sources)
    assert "http://" not in page and "https://" not in page and "<link" not in page  # openable offline
    assert page.count("<table>") == sum(line.startswith("|---") for line in md.splitlines())  # every table
    assert "<td>none-none-none-none</td>" in page
    for section in ("Coverage", "Top ten A+B hybrids", "Per-component impact", "Learning curves"):
        assert section in page
    # The bars' labels spelled out, not the old "1s/4x" shorthand.
    assert f"{F.count(1, 'setting')}, {F.count(4, 'run')}" == "1 setting, 4 runs"


def test_report_sections_are_a_list_to_extend(tmp_path):
    def extra(a):
        return R.Section("Missing arms", [f"{len(a.settings)} setting(s) looked at.\n"])

    out = tmp_path / "out"
    R.report([sac_only(tmp_path / "qs")], out, sections=[*R.SECTIONS, extra])
    assert "## Missing arms\n1 setting(s) looked at." in (out / "report.md").read_text()
    assert "<h2>Missing arms</h2>" in (out / "report.html").read_text()


def test_report_html_renders_in_headless_chromium(tmp_path):
    """The page in a real browser: the screenshot is not blank and every figure decodes."""
    import shutil
    import subprocess

    import matplotlib.image

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("no headless browser: `chromium` is not on PATH (Debian/Ubuntu: apt-get install -y chromium)")
    out = tmp_path / "out"
    R.report([synthetic(tmp_path / "results", n_variants=12)], out)
    written = sorted(p.name for p in out.glob("*.png"))
    page = (out / "report.html").read_text()
    assert len(img_sources(page)) == len(written) >= 5
    flags = [
        chromium,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        "--hide-scrollbars",
    ]

    def browse(*args, profile):
        return subprocess.run(
            [*flags, f"--user-data-dir={tmp_path / profile}", *args], capture_output=True, text=True, timeout=180
        )

    shot = tmp_path / "shot.png"
    browse(f"--screenshot={shot}", "--window-size=1200,3000", (out / "report.html").as_uri(), profile="p1")
    assert shot.is_file(), "chromium wrote no screenshot"
    img = matplotlib.image.imread(shot)[..., :3]
    assert img.shape[:2] == (3000, 1200), img.shape
    assert img.std() > 0.05, "the screenshot is blank"
    assert (img.min(axis=2) < 0.9).mean() > 0.02, "the screenshot is almost all white"
    colourful = (img.max(axis=2) - img.min(axis=2)) > 0.3  # the figures' bars, not black text on white
    assert colourful.mean() > 0.002, "no figure visible in the screenshot"
    # Every <img> decodes in the browser: a probe copy of the page counts them after the load event.
    probe = out / "probe.html"
    probe.write_text(
        page.replace(
            "</body>",
            "<script>addEventListener('load', () => document.body.setAttribute("
            "'data-decoded', [...document.images].filter(i => i.complete && i.naturalWidth > 0)"
            ".length));</script></body>",
        )
    )
    dom = browse("--dump-dom", probe.as_uri(), profile="p2").stdout
    assert f'data-decoded="{len(written)}"' in dom, dom[:300]
