"""The command line as a Unix tool: quiet in a closed pipe (``rdrl variants | head``), every option documented."""

import argparse
import os
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


def closed_pipe(cmd: list[str]) -> subprocess.CompletedProcess:
    """Runs ``cmd`` with stdout a pipe whose reader is closed before it writes (what ``| head`` does to a long
    listing): every write the command makes meets a broken pipe."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT, env=env)
    proc.stdout.close()
    err = proc.stderr.read().decode()
    proc.wait(timeout=120)
    return subprocess.CompletedProcess(cmd, proc.returncode, "", err)


def test_the_harness_does_break_the_pipe():
    """Control: a plain Python program that prints into that pipe does die with the traceback."""
    r = closed_pipe([sys.executable, "-c", "import time; time.sleep(0.3); print('x\\n' * 100_000)"])
    assert "BrokenPipeError" in r.stderr


@pytest.mark.parametrize(
    "args", [["variants"], ["--help"], ["train", "--help"]], ids=["variants", "help", "train-help"]
)
def test_closed_pipe_exits_quietly(args):
    r = closed_pipe([sys.executable, "-m", "experiments.cli", *args])
    assert "Traceback" not in r.stderr and "BrokenPipeError" not in r.stderr, r.stderr
    assert "Exception ignored" not in r.stderr, r.stderr
    assert r.returncode in (0, 141), (r.returncode, r.stderr)


def test_rdrl_variants_into_head():
    """The console script in a real shell pipeline, read one line and closed."""
    rdrl = pathlib.Path(sys.executable).with_name("rdrl")
    if not rdrl.exists():
        pytest.skip(f"the rdrl console script is not installed next to {sys.executable} (pip install -e .)")
    r = subprocess.run(
        ["bash", "-c", f"set -o pipefail; '{rdrl}' variants | head -n 1; echo status=$?"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
        env={**os.environ, "JAX_PLATFORMS": "cpu"},
    )
    assert r.stdout.splitlines()[0] == "none-none-none-none"
    assert "Traceback" not in r.stderr and "BrokenPipeError" not in r.stderr, r.stderr
    assert r.stdout.splitlines()[-1] in ("status=0", "status=141")


def test_pipe_safe_in_process(monkeypatch):
    from experiments import errors

    def broken():
        raise BrokenPipeError

    assert errors.pipe_safe(broken) == 141
    assert errors.pipe_safe(lambda x: x, 3) == 3


# --- every option says what it is and its default --------------------------------------------------------


def all_parsers():
    """(name, parser) of ``rdrl`` and every subcommand, delegated ones included."""
    import importlib

    from experiments import cli

    top = cli.build_parser()
    found = [("rdrl", top)]
    for action in top._actions:
        if isinstance(action, argparse._SubParsersAction):
            found += [(f"rdrl {name}", p) for name, p in action.choices.items()]
    for name, (module, _) in cli.DELEGATED.items():
        found.append((f"rdrl {name}", importlib.import_module(module).build_parser()))
    return found


def test_every_option_has_help_naming_its_default():
    parsers = all_parsers()
    assert {
        "rdrl train",
        "rdrl expert",
        "rdrl sweep",
        "rdrl demos",
        "rdrl report",
        "rdrl variants",
        "rdrl pretrain",
    } <= {n for n, _ in parsers}
    missing, no_default = [], []
    for name, parser in parsers:
        formatter = parser._get_formatter()
        for action in parser._actions:
            if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
                continue
            label = f"{name} {'/'.join(action.option_strings) or action.dest}"
            if not (action.help or "").strip() or action.help is argparse.SUPPRESS:
                missing.append(label)
                continue
            text = formatter._expand_help(action)  # fails on a stray % in the text
            default = action.default
            if action.option_strings and default not in (None, False, argparse.SUPPRESS) and "default" not in text:
                no_default.append(f"{label} (default {default!r}): {text!r}")
    assert not missing, "options without help: " + ", ".join(missing)
    assert not no_default, "options whose help does not name the default:\n" + "\n".join(no_default)


def test_preset_defaults_are_spelled_out_in_train_help():
    from rdrl_jax import defaults

    for name, parser in all_parsers():
        if name in ("rdrl train", "rdrl expert", "rdrl sweep"):
            text = " ".join(parser.format_help().split())
            pr, cube = defaults.POINTREACH, defaults.CUBE
            assert f"default {pr.steps:,} on PointReach, {cube.steps:,} on the cube tasks" in text, name
            assert "(default 16)" in text and "(default 0.8, the paper's)" in text, name
            seeds = 1 if name == "rdrl expert" else 4  # expert's own default, through set_defaults
            assert f"vmapped in one program (default {seeds})" in text, name
