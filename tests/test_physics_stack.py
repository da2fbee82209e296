"""The installed mujoco / mujoco-mjx pair is checked before MJX loads a model."""

import subprocess
import sys
import textwrap

import pytest

from envs import physics_stack


@pytest.mark.parametrize("mujoco_v, mjx_v", [("4.0.1", "3.17.0"), ("4.1.0", "4.1.0"), ("4.2.0", "4.3.0")])
def test_compatible_pairs_pass(mujoco_v, mjx_v):
    assert physics_stack.compatibility_error(mujoco_v, mjx_v) is None


@pytest.mark.parametrize("mujoco_v, mjx_v", [("4.1.0", "3.17.0"), ("4.1.0", "4.0.9"), ("5.0.0rc1", "4.1.0")])
def test_incompatible_pair_names_both_versions_and_the_fix(mujoco_v, mjx_v):
    message = physics_stack.compatibility_error(mujoco_v, mjx_v)
    assert message is not None and "\n" not in message
    assert f"mujoco {mujoco_v} with mujoco-mjx {mjx_v}" in message
    assert "constraints.txt" in message


def test_installed_pair_is_the_pinned_one():
    # CI installs with -c constraints.txt; a drift here means the lock and the check disagree.
    assert physics_stack.installed_versions() == (physics_stack.PINNED["mujoco"], physics_stack.PINNED["mujoco-mjx"])


def test_pins_agree_with_pyproject_and_constraints():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    for name in ("pyproject.toml", "constraints.txt"):
        text = root.joinpath(name).read_text()
        for dist, version in physics_stack.PINNED.items():
            assert f"{dist}=={version}" in text, (name, dist)


def _run(code: str, env_extra=None):
    import os

    env = dict(os.environ, **(env_extra or {}))
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, env=env)


# A mismatched install, simulated by making importlib.metadata report mujoco 4.1.0.
_FAKE_41 = """
import importlib.metadata as md
real = md.version
md.version = lambda name: "4.1.0" if name == "mujoco" else real(name)
"""


def test_mismatched_install_fails_env_import_with_one_line():
    proc = _run(
        _FAKE_41
        + """
try:
    import envs
    envs.make("PickCube", "panda")
except ImportError as e:
    print(type(e).__name__, "|", e)
"""
    )
    assert "IncompatiblePhysicsStack | mujoco 4.1.0 with mujoco-mjx 3.17.0" in proc.stdout, proc.stderr


def test_cli_reports_a_mismatched_install_in_one_line_exit_2(tmp_path):
    proc = _run(
        _FAKE_41
        + f"""
import sys
from experiments.cli import main
sys.exit(main(["train", "--task", "PickCube", "--steps", "10", "--out", {str(tmp_path / "run")!r}]))
"""
    )
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().startswith("rdrl: error: mujoco 4.1.0 with mujoco-mjx 3.17.0")


def test_skip_variable_lets_an_untested_pair_through():
    proc = _run(
        _FAKE_41
        + """
from envs import physics_stack
physics_stack.check()
print("ok")
""",
        {physics_stack.SKIP_ENV: "1"},
    )
    assert proc.stdout.strip() == "ok", proc.stderr


def test_import_mjx_keeps_warp_notices_off_stdout():
    proc = _run("from envs import physics_stack; physics_stack.import_mjx(); print('done')")
    assert proc.stdout.strip() == "done", proc.stdout


def test_cli_imports_print_no_warp_notice_but_a_real_warning():
    # What `rdrl train --task PointReach` imports before it trains: PointReach reaches mujoco.mjx through brax, not
    # import_mjx, and must print neither warp line either; a real warning still comes through on stderr.
    proc = _run("""
import warnings
import envs
import experiments.cli, experiments.train
envs.make("PointReach")
warnings.warn("a real warning")
print("done")
""")
    assert proc.returncode == 0, proc.stderr
    assert "Failed to import" not in proc.stdout + proc.stderr
    assert "UserWarning: a real warning" in proc.stderr
    assert proc.stdout.strip() == "done", proc.stdout


def test_warp_notices_dropped_passes_other_lines_and_warnings(capsys):
    import warnings

    with pytest.warns(UserWarning, match="still shown"):
        with physics_stack.warp_notices_dropped():
            print("Failed to import warp: No module named 'warp'")
            print("Failed to import mujoco_warp: No module named 'warp'")
            print("something else mjx says")
            warnings.warn("still shown", stacklevel=1)
    assert capsys.readouterr().out == "something else mjx says\n"
