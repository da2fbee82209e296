"""The layers import one way: the library (``rdrl_jax``) imports neither the CLI (``experiments``) nor the lab, and no
module of the package (``rdrl_jax``, ``envs``, ``experiments``, ``benchmarks``) imports the lab, so ``lab/`` can be
deleted and the package still works. Imports are read with ``ast``, the lazy ones inside functions included."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = ("rdrl_jax", "envs", "experiments", "benchmarks")


def _imports(path: pathlib.Path):
    """(line, top-level name) of every absolute import in ``path``; relative imports stay inside their package."""
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.lineno, node.module.split(".")[0]
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            yield node.lineno, node.args[0].value.split(".")[0]  # importlib.import_module("lab....")


def _offenders(folders, forbidden):
    files = [p for d in folders for p in sorted((ROOT / d).rglob("*.py"))]
    assert len(files) > 30, folders  # the walk found the packages
    return [
        f"{p.relative_to(ROOT)}:{line} imports {name}" for p in files for line, name in _imports(p) if name in forbidden
    ]


def test_no_package_module_imports_the_lab():
    assert not _offenders(PACKAGE, {"lab"})


def test_the_library_imports_neither_the_cli_nor_the_lab():
    assert not _offenders(["rdrl_jax"], {"experiments", "lab"})


def test_the_learner_and_the_envs_do_not_import_each_other():
    """The learner runs on any brax-style env it is given, and the tasks are tested without any learning code;
    only the validation harness (``envs/validation``) runs exported policies of the learner."""
    assert not _offenders(["rdrl_jax"], {"envs", "benchmarks"})
    tasks = [p for p in sorted((ROOT / "envs").rglob("*.py")) if "validation" not in p.parts]
    assert len(tasks) > 15
    assert not [
        f"{p.relative_to(ROOT)}:{line}"
        for p in tasks
        for line, name in _imports(p)
        if name in {"rdrl_jax", "experiments", "benchmarks"}
    ]


@pytest.mark.parametrize(
    "source, found",
    [
        ("import lab.validation.sets\n", ["lab"]),
        ("from lab.validation import what_if\n", ["lab"]),
        ("def f():\n    from lab import x\n", ["lab"]),
        ("import importlib\nimportlib.import_module('lab.gpu')\n", ["importlib", "lab"]),
        ("from . import lab\nimport laboratory\n", ["laboratory"]),
    ],
)
def test_imports_are_read_lazy_and_dynamic_ones_too(tmp_path, source, found):
    path = tmp_path / "m.py"
    path.write_text(source)
    assert [name for _, name in _imports(path)] == found
