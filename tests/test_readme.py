"""The README's promises: its two commands as CI and a newcomer run them, its code example runs, and every
relative link in the guides points at a file (and heading) that exists."""

import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
GUIDES = [
    ROOT / "README.md",
    ROOT / "CONTRIBUTING.md",
    ROOT / "benchmarks" / "README.md",
    *sorted((ROOT / "docs").glob("*.md")),
]


def test_readme_has_the_install_and_test_commands():
    assert (
        'python3 -m venv .venv && . .venv/bin/activate && pip install -e ".[dev]" -c constraints.txt && '
        "rdrl train --task PointReach --seeds 4"
    ) in README
    assert 'python -m pytest -n 2 -m "not slow"' in README  # .ci/run runs this
    assert 'python -m pytest -n 2 -m "not slow"' in (ROOT / ".ci" / "run").read_text()


def test_readme_is_a_short_guide():
    assert len(README.splitlines()) <= 200


def test_readme_code_example_runs(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README, flags=re.S)
    assert blocks, "the README has a python example"
    for code in blocks:
        exec(compile(code, "README.md", "exec"), {"__name__": "readme_example"})
    assert "critic loss" in capsys.readouterr().out


def _slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces as hyphens."""
    text = re.sub(r"[`*]", "", heading.strip().lower())
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def _anchors(path: pathlib.Path) -> set:
    return {_slug(m.group(1)) for m in re.finditer(r"^#+ (.*)$", path.read_text(), flags=re.M)}


@pytest.mark.parametrize("guide", GUIDES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(guide):
    text = re.sub(r"```.*?```", "", guide.read_text(), flags=re.S)
    for target in re.findall(r"\]\(([^)\s]+)\)", text):
        if re.match(r"[a-z]+:", target):
            continue  # a web address
        file, _, anchor = target.partition("#")
        dest = (guide.parent / file).resolve() if file else guide
        assert dest.exists(), f"{guide.name}: {target}"
        if anchor and dest.suffix == ".md":
            assert anchor in _anchors(dest), f"{guide.name}: {target}"
