"""Built-in job specs: the YAML files in the repository's jobs/ folder, addressable by name."""

from __future__ import annotations

from pathlib import Path

JOBS_DIR = Path(__file__).resolve().parent.parent / "jobs"
DEFAULT_JOB = "smoke"


def preset_names() -> list[str]:
    """Names of the built-in job specs, sorted."""
    return sorted(p.stem for p in JOBS_DIR.glob("*.yaml"))


def resolve_job(job: str | None) -> Path:
    """A job argument as a path: an existing file, or the name of a built-in spec (default: smoke)."""
    if job is None:
        job = DEFAULT_JOB
    path = Path(job)
    if path.exists():
        return path
    preset = JOBS_DIR / f"{job}.yaml"
    if "/" not in job and preset.exists():
        return preset
    known = ", ".join(preset_names()) or "none"
    raise FileNotFoundError(f"no job spec file '{job}' and no built-in job of that name (built-in: {known})")
