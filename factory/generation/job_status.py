"""`factory status`: a job's progress from its ledger and the state of its driver, while it runs or after."""

from __future__ import annotations

import os
from typing import Any

from factory.core.errors import NotFound
from factory.core.formats import LedgerRecord, dump
from factory.core.locking import LockOwner, lock_state
from factory.core.storage import OutputStore
from factory.generation.job_output import absolute_uri
from factory.generation.ledger import made_now, read_ledger_record

_OWNER_FIELDS = tuple(LockOwner.__dataclass_fields__)
# The ledger's fields a status summary shows as they are.
_SUMMARY_FIELDS = ("job", "config_hash", "started", "updated", "finished", "note", "totals")
SHOWN_PROBLEMS = 20  # per kind, in the text form


def read_status(uri: str) -> tuple[LedgerRecord, dict[str, Any] | None]:
    """The job output's ledger and its driver's lock state (:func:`factory.core.locking.lock_state`); NotFound,
    saying why, where there is no ledger (not a job's output, or a job in its first seconds)."""
    store = OutputStore(absolute_uri(uri))
    if store.is_local and os.path.lexists(store.local_path("")) and not store.is_dir(""):
        raise NotFound(f"{uri} is a file, not a job's output folder")
    ledger = read_ledger_record(store)
    driver = lock_state(store)
    if ledger is None:
        if driver is not None and driver.get("alive"):
            # The driver writes the ledger once Ray is up and the plan is written: a job in its first seconds.
            raise NotFound(f"{uri} has no ledger.json yet: a job is starting there ({_owner(driver).describe()})")
        raise NotFound(f"{uri} has no ledger.json (no job has started there)")
    return ledger, driver


def status_document(ledger: LedgerRecord, driver: dict[str, Any] | None) -> dict[str, Any]:
    """The JSON of ``factory status --json``: the ledger's summary fields, its failed and quarantined entries, the
    driver's lock state."""
    document = dump(ledger)
    summary = {k: document[k] for k in _SUMMARY_FIELDS}
    summary["problems"] = {
        kind: {k: dump(e) for k, e in entries.items()} for kind, entries in _problems(ledger).items()
    }
    return {**summary, "driver": driver}


def status_lines(ledger: LedgerRecord, driver: dict[str, Any] | None) -> list[str]:
    """The text of ``factory status``: the job and its state, the counts, the datapoints and the latest run's rate,
    the ledger's note, and the first :data:`SHOWN_PROBLEMS` failed or quarantined entries of each kind."""
    t = ledger.totals
    elapsed = (ledger.finished or ledger.updated) - ledger.started
    lines = [f"job        {ledger.job} ({_state(ledger, driver)}, {elapsed:.0f} s)  config {ledger.config_hash[:16]}…"]
    for kind, counts in (("objects", t.objects), ("shards", t.shards)):
        listed = ", ".join(f"{v} {k}" for k, v in counts.items() if v)
        lines.append(f"{kind:<10} {sum(counts.values())}: {listed or 'none'}")
    frac = t.positives / max(t.datapoints, 1)
    made = made_now(ledger.shards.values())  # the rate is the latest run's: a resume keeps what was there
    lines.append(
        f"datapoints {t.datapoints:,} ({frac:.1%} positive); the latest run made {made:,}, "
        f"{made / max(elapsed, 1e-9):,.0f}/s"
    )
    if ledger.note:
        lines.append(f"note       {ledger.note}")
    for kind, entries in _problems(ledger).items():
        lines += [f"{e.state:<11} {kind[:-1]} {key}: {e.reason}" for key, e in list(entries.items())[:SHOWN_PROBLEMS]]
    return lines


def _owner(driver: dict[str, Any]) -> LockOwner:
    return LockOwner(**{k: driver[k] for k in _OWNER_FIELDS})


def _state(ledger: LedgerRecord, driver: dict[str, Any] | None) -> str:
    """Running (by whom), finished, stopped (and how to continue), or unknown (a damaged lock file)."""
    if driver is not None and "damaged" in driver:
        return f"unknown: its lock file {driver['damaged']}"
    if driver is not None and driver["alive"]:
        return f"running: {_owner(driver).describe()}"
    if ledger.finished:
        return "finished"
    if driver is not None:
        return f"stopped: its driver (pid {driver['pid']} on {driver['host']}) is gone; factory resume continues"
    return "stopped; factory resume continues"


def _problems(ledger: LedgerRecord) -> dict[str, dict[str, Any]]:
    """The failed and quarantined entries of each kind (objects, shards), by key."""
    return {
        kind: {k: e for k, e in getattr(ledger, kind).items() if e.state in ("failed", "quarantined")}
        for kind in ("objects", "shards")
    }
