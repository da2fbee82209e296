"""A module fits one sitting: no file in rdrl_jax/, envs/ or experiments/ over 550 lines. The cap was 400 lines
of hand-wrapped code; ``ruff format`` lays the same code out in about 14 % more lines (27,515 -> 31,387 over the
repository's Python), and the modules are grouped by idea, not cut to fit a number."""

import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
LIMIT = 550


def test_no_library_or_cli_module_is_longer_than_one_sitting():
    files = [p for d in ("rdrl_jax", "envs", "experiments") for p in sorted((ROOT / d).rglob("*.py"))]
    assert len(files) > 30  # the walk found the packages
    long = {str(p.relative_to(ROOT)): n for p in files if (n := len(p.read_text().splitlines())) > LIMIT}
    assert not long, f"over {LIMIT} lines: {long}"
