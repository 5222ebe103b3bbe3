"""Where a result came from: code version, package versions, host."""

from __future__ import annotations

import platform
import subprocess
from functools import lru_cache
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from factory import __version__

KEY_PACKAGES = (
    "numpy",
    "scipy",
    "trimesh",
    "embreex",
    "python-fcl",
    "manifold3d",
    "pyrender",
    "PyOpenGL",
    "zarr",
    "h5py",
    "ray",
    "torch",
    "pydantic",
)

_REPO = Path(__file__).resolve().parents[2]


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(_REPO), *args], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


@lru_cache(maxsize=1)
def code_version() -> dict[str, object]:
    """The package version, and the git commit and dirty flag when running from a checkout (else null)."""
    commit = _git("rev-parse", "HEAD")
    status = _git("status", "--porcelain", "--untracked-files=no") if commit else None
    return {"package": __version__, "git_commit": commit, "git_dirty": None if status is None else bool(status)}


@lru_cache(maxsize=4)
def package_versions(extra: tuple[str, ...] = ()) -> dict[str, str | None]:
    """Installed versions of the packages that can change the generated data, and of ``extra`` ones."""
    found: dict[str, str | None] = {}
    for name in (*KEY_PACKAGES, *extra):
        try:
            found[name] = version(name)
        except PackageNotFoundError:
            found[name] = None
    found["python"] = platform.python_version()
    return found
