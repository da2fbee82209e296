"""A module fits one sitting: no file in rdrl_jax/, envs/ or experiments/ over 400 lines (the layout rule of the
library's one-module-per-idea reshaping; the ManiSkill fixture generator, once excepted, is split into
maniskill_*.py)."""

import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
LIMIT = 400


def test_no_library_or_cli_module_is_longer_than_one_sitting():
    files = [p for d in ("rdrl_jax", "envs", "experiments") for p in sorted((ROOT / d).rglob("*.py"))]
    assert len(files) > 30  # the walk found the packages
    long = {str(p.relative_to(ROOT)): n for p in files
            if (n := len(p.read_text().splitlines())) > LIMIT}
    assert not long, f"over {LIMIT} lines: {long}"
