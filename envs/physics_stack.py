"""The physics stack this project runs on, checked before MJX is imported.

Why: mujoco-mjx reads ``MjModel`` fields by name, so a mujoco newer than the mjx it is paired with fails deep
inside model loading (mujoco 4.1.0 with mujoco-mjx 3.17.0: ``MjModel`` has no ``geom_solmix``). pip happily pairs
them when the pins are loose. ``import_mjx()`` turns that into one line naming both versions and the fix.

It also swallows the two lines mujoco.mjx prints on import when the optional ``warp`` backend is absent
(``Failed to import warp: ...``): this project never uses MJX's warp backend, and the lines read like an error.
Anything else mjx prints on import is passed through.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import io
import os
import sys

# The pairs run and validated here (parity tables in envs/validation/); pyproject.toml pins the first.
KNOWN_COMPATIBLE = {("4.0.1", "3.17.0"), ("4.1.0", "4.1.0")}
PINNED = {"mujoco": "4.0.1", "mujoco-mjx": "3.17.0"}
SKIP_ENV = "RDRL_SKIP_PHYSICS_CHECK"  # set to 1 to try an untested pair anyway
_WARP_LINES = ("Failed to import warp:", "Failed to import mujoco_warp:")


class IncompatiblePhysicsStack(ImportError):
    """The installed mujoco and mujoco-mjx are known not to work together."""


def _release(version: str) -> tuple[int, ...]:
    """'4.1.0' -> (4, 1); pre-release and local tags are ignored (only major.minor decide field layout)."""
    parts = []
    for piece in version.split(".")[:2]:
        digits = "".join(ch for ch in piece if ch.isdigit())
        parts.append(int(digits or 0))
    return tuple(parts)


def compatibility_error(mujoco_version: str, mjx_version: str) -> str | None:
    """One line explaining why the pair cannot work, or ``None`` if it can.

    A pair run here is compatible; otherwise mjx must be at least as new (major.minor) as mujoco, because mjx
    mirrors the ``MjModel`` of its own release and a newer mujoco renames or adds fields it then misses.
    """
    if (mujoco_version, mjx_version) in KNOWN_COMPATIBLE:
        return None
    if _release(mjx_version) >= _release(mujoco_version):
        return None
    return (
        f"mujoco {mujoco_version} with mujoco-mjx {mjx_version} cannot load models (mjx is older than "
        f"mujoco): install the versions in constraints.txt, `pip install -e . -c constraints.txt` "
        f"(mujoco=={PINNED['mujoco']}, mujoco-mjx=={PINNED['mujoco-mjx']}); set {SKIP_ENV}=1 to try anyway"
    )


def installed_versions() -> tuple[str, str]:
    """(mujoco, mujoco-mjx) versions from the installed distributions' metadata (no import needed)."""
    try:
        return importlib.metadata.version("mujoco"), importlib.metadata.version("mujoco-mjx")
    except importlib.metadata.PackageNotFoundError as e:
        raise IncompatiblePhysicsStack(
            f"{e.name} is not installed: install the project, `pip install -e . -c constraints.txt`"
        ) from None


def check() -> None:
    """Raises ``IncompatiblePhysicsStack`` (one line) when the installed pair cannot work."""
    if os.environ.get(SKIP_ENV, "") not in ("", "0"):
        return
    message = compatibility_error(*installed_versions())
    if message:
        raise IncompatiblePhysicsStack(message)


@contextlib.contextmanager
def warp_notices_dropped():
    """Drops mjx's two warp-backend lines from what the block prints on stdout; every other line is printed.

    mujoco.mjx prints them when it is first imported, also when brax imports it (``brax.envs.base`` does).
    Warnings and stderr are untouched.
    """
    captured = io.StringIO()
    try:
        with contextlib.redirect_stdout(captured):
            yield
    finally:
        for line in captured.getvalue().splitlines():
            if not line.startswith(_WARP_LINES):
                print(line)


def import_mjx():
    """Checks the pair, then imports and returns ``mujoco.mjx`` without its warp-backend notices."""
    check()
    if "mujoco.mjx" in sys.modules:
        return sys.modules["mujoco.mjx"]
    with warp_notices_dropped():
        import mujoco.mjx as mjx
    return mjx
