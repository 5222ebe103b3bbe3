"""Built-in specs: the YAML files in the repository's jobs/ folder, addressable by name.

Job specs and training specs live side by side; a training spec says ``kind: train`` at its top level.
"""

from __future__ import annotations

from pathlib import Path

import yaml  # type: ignore[import-untyped]  # PyYAML ships no types; types-PyYAML is not a dependency

from factory.core.errors import NotFound


class SpecNotFound(NotFound, FileNotFoundError):
    """No spec file of that name and no built-in spec of that name."""


JOBS_DIR = Path(__file__).resolve().parents[2] / "jobs"
DEFAULT_JOB = "smoke"
DEFAULT_TRAIN = "gqcnn-2017"


def spec_kind(path: Path) -> str:
    """'train' for a YAML file whose top level says ``kind: train``, else 'job' (unreadable files included)."""
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError):
        return "job"
    return "train" if isinstance(data, dict) and data.get("kind") == "train" else "job"


def preset_names(kind: str = "job") -> list[str]:
    """Names of the built-in specs of ``kind`` ('job' or 'train'), sorted."""
    return sorted(p.stem for p in JOBS_DIR.glob("*.yaml") if spec_kind(p) == kind)


def _resolve(name: str | None, default: str, kind: str) -> Path:
    name = default if name is None else name
    path = Path(name)
    if path.exists():
        return path
    preset = JOBS_DIR / f"{name}.yaml"
    if "/" not in name and preset.exists() and spec_kind(preset) == kind:
        return preset
    what = "job" if kind == "job" else "training"
    known = ", ".join(preset_names(kind)) or "none"
    raise SpecNotFound(f"no {what} spec file '{name}' and no built-in {what} spec of that name ({known})")


def resolve_job(job: str | None) -> Path:
    """A job argument as a path: an existing file, or the name of a built-in job spec (default: smoke)."""
    return _resolve(job, DEFAULT_JOB, "job")


def resolve_train(spec: str | None) -> Path:
    """A training-spec argument as a path: an existing file, or a built-in training spec (default: gqcnn-2017)."""
    return _resolve(spec, DEFAULT_TRAIN, "train")
