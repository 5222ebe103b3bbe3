"""The job ledger: the state of every planned object and shard, kept by the driver alone.

The driver rewrites ``ledger.json`` atomically (at most once a second, and at every change of phase), so
any process can read a consistent snapshot while the job runs (`factory status`). A rewrite costs time in
proportion to the entries (a full Dex-Net job has some 7,600), so a large ledger is rewritten less often: at most
:data:`FLUSH_SHARE` of the driver's time goes to it, however large the job.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import get_args

from factory.core.formats import LedgerEntry, LedgerRecord, LedgerState, LedgerTotals, read_record, write_record
from factory.core.layout import LEDGER_FILE
from factory.core.storage import OutputStore

STATES: tuple[str, ...] = get_args(LedgerState)  # planned, running, retrying, done, failed, quarantined
FLUSH_SHARE = 0.02  # the most of the driver's time that timed rewrites of ledger.json may take


@dataclass
class Entry:
    """One object or shard. ``reason`` says why it failed or was quarantined."""

    state: str = "planned"
    attempts: int = 0
    reason: str | None = None
    object_id: str | None = None
    pose_index: int | None = None
    datapoints: int | None = None
    positives: int | None = None
    reused: bool = False


def made_now(shards: Iterable[Entry | LedgerEntry]) -> int:
    """Datapoints of the committed shards among ``shards`` that the recording run made itself (not ``reused``):
    a resume's rate is of these, not of the whole job."""
    return sum(e.datapoints or 0 for e in shards if e.state == "done" and not e.reused)


class Ledger:
    """Driver-side record of a job's progress, flushed to the output as ``ledger.json``."""

    def __init__(self, store: OutputStore, job: str, config_hash: str, flush_interval_s: float = 1.0) -> None:
        self.store = store
        self.job = job
        self.config_hash = config_hash
        self.objects: dict[str, Entry] = {}
        self.shards: dict[str, Entry] = {}
        self.started = time.time()
        self.finished: float | None = None
        self.note = ""
        self._interval = flush_interval_s
        self._wait = flush_interval_s  # the interval, or longer where a rewrite costs more than FLUSH_SHARE of it
        self._last_flush = 0.0

    def counts(self, table: dict[str, Entry]) -> dict[str, int]:
        found = {s: 0 for s in STATES}
        for entry in table.values():
            found[entry.state] += 1
        return found

    def datapoints(self) -> int:
        return sum(e.datapoints or 0 for e in self.shards.values() if e.state == "done")

    def datapoints_made(self) -> int:
        """Datapoints of the shards this driver made (not kept from an earlier run): what its time produced."""
        return made_now(self.shards.values())

    def positives(self) -> int:
        return sum(e.positives or 0 for e in self.shards.values() if e.state == "done")

    def record(self) -> LedgerRecord:
        """The snapshot ``ledger.json`` holds."""
        return LedgerRecord(
            format_version=1,
            job=self.job,
            config_hash=self.config_hash,
            started=self.started,
            updated=time.time(),
            finished=self.finished,
            note=self.note,
            totals=LedgerTotals(
                objects=self.counts(self.objects),
                shards=self.counts(self.shards),
                datapoints=self.datapoints(),
                positives=self.positives(),
            ),
            # vars, not dataclasses.asdict: an Entry holds only scalars, and asdict's deep copy was most of a
            # rewrite's cost.
            objects={k: LedgerEntry(**vars(v)) for k, v in sorted(self.objects.items())},
            shards={k: LedgerEntry(**vars(v)) for k, v in sorted(self.shards.items())},
        )

    def flush(self, force: bool = False) -> None:
        """Rewrite ledger.json: with ``force`` now, else when the wait since the last rewrite is over (the
        interval, stretched so that rewrites take at most :data:`FLUSH_SHARE` of the time)."""
        if force or time.monotonic() - self._last_flush >= self._wait:
            start = time.perf_counter()
            write_record(self.store, LEDGER_FILE, self.record())
            self._wait = max(self._interval, (time.perf_counter() - start) / FLUSH_SHARE)
            self._last_flush = time.monotonic()


def read_ledger_record(store: OutputStore) -> LedgerRecord | None:
    """The last ledger snapshot of a job output, or None if there is none; DamagedRecord when it is damaged."""
    return read_record(LedgerRecord, store, LEDGER_FILE) if store.exists(LEDGER_FILE) else None
