"""Reading a job output back: its job.json and plan.json checked against each other, and its shard manifests'
counts against their arrays. Used by the driver (resume) and by the offline tools (merge, audit, status), which
therefore need neither the scheduler nor the task bodies."""

from __future__ import annotations

import os

from factory.core.errors import Refused
from factory.core.formats import JOB_FORMAT, JobRecord, PlanRecord, read_record
from factory.core.hashing import canonical_json
from factory.core.layout import JOB_FILE, PLAN_FILE
from factory.core.spec import JobSpec, parse_recorded_spec
from factory.core.storage import OutputStore
from factory.generation.job_plan import duplicate_ids, make_plan


class JobMismatch(Refused, ValueError):
    """The output already holds a job with a different spec; the message lists the differences."""


def absolute_uri(uri: str) -> str:
    """Local paths made absolute, so workers on any node (and any working directory) find the output."""
    return uri if "://" in uri else os.path.abspath(uri)


def job_record(spec: JobSpec) -> JobRecord:
    """The job.json of a new job of ``spec``: the current format, and its config hash."""
    return JobRecord(
        format_version=JOB_FORMAT,
        job=spec.name,
        config_hash=spec.config_hash(JOB_FORMAT),
        spec=spec.model_dump(mode="json"),
    )


def read_job(store: OutputStore) -> tuple[JobRecord, JobSpec]:
    """job.json and its spec, refused (:class:`JobMismatch`) when the spec no longer hashes, the way of the file's
    format, to the config hash the file records: then it does not say how the output's shards were made (a
    hand-edited seed, say)."""
    job = read_record(JobRecord, store, JOB_FILE)
    spec = parse_recorded_spec(job.spec, store.url(JOB_FILE))
    actual = spec.config_hash(job.format_version)
    if actual != job.config_hash:
        raise JobMismatch(
            f"{store.url(JOB_FILE)}: its spec hashes to config {actual[:16]}…, but the file records "
            f"{job.config_hash[:16]}…, the config its shards were made under; was it edited by hand?"
        )
    return job, spec


def read_plan(store: OutputStore) -> PlanRecord:
    """plan.json as written (:class:`DamagedRecord` when damaged, FileNotFoundError when absent)."""
    return read_record(PlanRecord, store, PLAN_FILE)


def plan_objects_json(plan: PlanRecord) -> str:
    """The canonical JSON of a plan's objects: two plans list the same objects when these are equal."""
    return canonical_json([o.model_dump(mode="json") for o in plan.objects])


def verify_plan(store: OutputStore, spec: JobSpec, format_version: int) -> tuple[PlanRecord, bool]:
    """plan.json, checked against the plan ``spec`` makes in a job of ``format_version`` (the plan is derived from
    the spec): a mismatch raises :class:`JobMismatch` naming what differs. Returns (plan, verified); verified is
    False when the objects cannot be listed again (a mesh folder that has moved), and the stored plan is then all
    there is."""
    from factory.generation.objects import SourceError

    stored = read_plan(store)
    try:
        expected = make_plan(spec, format_version).record()
    except SourceError:
        return stored, False
    if plan_objects_json(stored) != plan_objects_json(expected):
        ids = [o.object_id for o in stored.objects]
        want = [o.object_id for o in expected.objects]
        gone, extra = sorted(set(want) - set(ids)), sorted(set(ids) - set(want))
        detail = f"{len(ids)} objects where the spec makes {len(want)}"
        if gone:
            detail += f"; missing {', '.join(gone[:10])}" + (" …" if len(gone) > 10 else "")
        if extra:
            detail += f"; not in the spec {', '.join(extra[:10])}" + (" …" if len(extra) > 10 else "")
        twice = duplicate_ids(ids)
        if twice:
            detail += f"; named more than once {', '.join(twice[:10])}"
        elif not gone and not extra:
            detail += "; the same ids with other sources, order or content"
        raise JobMismatch(f"{store.url(PLAN_FILE)} is not the plan of its job's spec: {detail}")
    return stored, True
