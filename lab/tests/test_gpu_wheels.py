"""lab/gpu/gpu_wheels.sh names every package a GPU job imports beyond the lent machine's image (jax, flax,
optax, chex, orbax-checkpoint, numpy, scipy, PyTorch and what they require): the job's entry modules import, and
`rdrl plan` and a short training run complete, in a process that refuses every other installed distribution, as
the GPU machine would."""

import importlib.metadata as md
import pathlib
import re
import subprocess
import sys

REPO = pathlib.Path(__file__).resolve().parents[2]
IMAGE = ["jax", "flax", "optax", "chex", "orbax-checkpoint", "numpy", "scipy"]
# PyTorch's own requirements (torch is not installed on this machine, so they are named by hand).
TORCH_NEEDS = ["torch", "filelock", "sympy", "mpmath", "networkx", "jinja2", "markupsafe", "fsspec", "setuptools"]


def _norm(name):
    return name.lower().replace("_", "-")


def _closure(roots):
    seen, stack = set(), list(roots)
    while stack:
        name = _norm(stack.pop())
        if name in seen:
            continue
        seen.add(name)
        try:
            stack += [
                re.split(r"[ ;<>=!~\[(]", r, maxsplit=1)[0] for r in md.requires(name) or [] if "extra ==" not in r
            ]
        except md.PackageNotFoundError:
            pass
    return seen


def _wheel_list():
    text = (REPO / "lab" / "gpu" / "gpu_wheels.sh").read_text()
    return re.search(r'PACKAGES="([^"]*)"', text).group(1).split()


# Runs in a child: a finder that refuses any top-level module whose distribution is installed here but not
# allowed (stdlib and the project itself map to no refused distribution), then the GPU job's imports.
_CHILD = r"""
import importlib.abc, importlib.metadata as md, sys
allowed = set(sys.argv[1].split(","))
owners = {top: {d.lower().replace("_", "-") for d in dists} for top, dists in md.packages_distributions().items()}
refused = set()
class Refuse(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        dists = owners.get(name.split(".")[0], set())
        if dists and not dists & allowed:
            refused.add(name.split(".")[0])
            raise ModuleNotFoundError(f"not on the GPU image: {name}", name=name)
sys.meta_path.insert(0, Refuse())
import envs, rdrl_jax, experiments.cli, experiments.arm, experiments.train, rdrl_jax.variants
from envs import physics_stack
physics_stack.import_mjx()
experiments.cli.main(["plan", "--study", "pickcube_panda_v1"])
# A short training run reaches the lazy imports (TensorBoard's writer, the checkpointer).
assert experiments.cli.main(["train", "--task", "PointReach", "--seeds", "1", "--steps", "200", "--learning-starts",
                             "100", "--eval-every", "200", "--out", sys.argv[2]]) in (0, None)
print("refused (optional imports):", sorted(refused))
"""


def test_gpu_job_imports_with_only_the_image_and_the_listed_wheels(tmp_path):
    listed = {_norm(n) for n in _wheel_list()}
    allowed = _closure(IMAGE) | set(TORCH_NEEDS) | listed | {"rdrl-jax"}
    proc = subprocess.run(
        [sys.executable, "-c", _CHILD, ",".join(sorted(allowed)), str(tmp_path / "run")],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "missing" in proc.stdout  # `rdrl plan` printed its table of missing arms
    assert list((tmp_path / "run" / "tb").iterdir()) and (tmp_path / "run" / "curves.csv").exists()


def test_every_listed_wheel_is_locked_and_needed():
    locked = {
        _norm(line.split("==")[0])
        for line in (REPO / "constraints.txt").read_text().splitlines()
        if "==" in line and not line.startswith("#")
    }
    listed = [_norm(n) for n in _wheel_list()]
    assert set(listed) <= locked
    # None of them is already on the image: a wheel carried for nothing costs the 64 MiB carry limit.
    assert not set(listed) & _closure(IMAGE)
