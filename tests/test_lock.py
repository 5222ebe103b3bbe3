"""requirements.lock (what scripts/setup.sh, the image and every node install, in pip's hash-checking mode) agrees
with pyproject.toml: every dependency of the project and of each extra is locked, at a version its specifier
allows (an exact pin exactly), with the packages its own extras pull in (``ray[default,client,train]``: the
dashboard, the Jobs API and Ray Client), and every locked line carries a sha256. Regenerate a lock that fails
here with ``bash scripts/setup.sh --lock``."""

from __future__ import annotations

import importlib.metadata
import re
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

REPO = Path(__file__).resolve().parent.parent
PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==(\S+)")


def _locked() -> dict[str, tuple[Version, list[str]]]:
    """Canonical package name -> (locked version, the sha256 hashes of its entry)."""
    found: dict[str, tuple[Version, list[str]]] = {}
    name = None
    for line in (REPO / "requirements.lock").read_text().splitlines():
        match = PIN.match(line)
        if match:
            name = canonicalize_name(match[1])
            assert name not in found, f"{match[1]} is locked twice"
            found[name] = (Version(match[2]), [])
        elif name and line.strip().startswith("--hash=sha256:"):
            found[name][1].append(line.strip().removeprefix("--hash=sha256:").rstrip(" \\"))
        elif line and not line.startswith((" ", "#")):
            raise AssertionError(f"requirements.lock: a line that is neither a pin nor a comment: {line!r}")
    return found


def _declared() -> list[tuple[str, Requirement]]:
    """(where, requirement) for every dependency of pyproject.toml: the base and each extra."""
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    found = [("dependencies", Requirement(r)) for r in project["dependencies"]]
    for extra, requirements in project.get("optional-dependencies", {}).items():
        found += [(f"extra {extra}", Requirement(r)) for r in requirements]
    return found


LOCKED = _locked()
DECLARED = _declared()


def test_the_lock_holds_packages_with_hashes():
    assert len(LOCKED) > 50  # the base alone pulls in more: not an empty or truncated lock
    unhashed = [name for name, (_, hashes) in LOCKED.items() if not hashes]
    assert not unhashed, f"locked without a sha256: {unhashed}"
    assert all(re.fullmatch(r"[0-9a-f]{64}", h) for _, hashes in LOCKED.values() for h in hashes)


@pytest.mark.parametrize(("where", "requirement"), DECLARED, ids=[str(r) for _, r in DECLARED])
def test_every_declared_dependency_is_locked_as_declared(where, requirement):
    name = canonicalize_name(requirement.name)
    assert name in LOCKED, f"{requirement} ({where} in pyproject.toml) is missing from requirements.lock"
    version = LOCKED[name][0]
    assert requirement.specifier.contains(version, prereleases=True), (
        f"requirements.lock has {requirement.name}=={version}, which {where} in pyproject.toml ({requirement}) excludes"
    )


@pytest.mark.parametrize(
    "requirement", [r for _, r in DECLARED if r.extras], ids=[str(r) for _, r in DECLARED if r.extras]
)
def test_the_extras_of_a_dependency_are_locked(requirement):
    """What ``ray[default,client,train]`` adds (aiohttp and grpcio for the dashboard and Ray Client, …), read from
    the installed distribution's metadata: installed from the lock at the locked version."""
    dist = importlib.metadata.distribution(requirement.name)
    assert Version(dist.version) == LOCKED[canonicalize_name(requirement.name)][0], "installed ≠ locked: run setup"
    missing = []
    for line in dist.requires or []:
        needed = Requirement(line)
        if needed.marker is None:
            continue  # a base dependency of the package: a hash-checking install refuses a lock without it
        if any(needed.marker.evaluate({"extra": extra}) for extra in requirement.extras):
            if canonicalize_name(needed.name) not in LOCKED:
                missing.append(str(needed))
    assert not missing, f"{requirement} needs these, missing from requirements.lock: {missing}"
