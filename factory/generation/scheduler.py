"""Running a job on Ray: a local Ray started in-process, or an existing cluster.

The driver owns the plan and the ledger and never blocks on a single task: it keeps at most
``max_in_flight`` tasks submitted (``ray.wait`` backpressure), wakes at least once a second, and cancels
and resubmits any task that has been running longer than ``shard_timeout_s`` (a watchdog for the hangs Ray
is known to show after node loss). Running is measured from the task's start, not its submission: a task
waiting for a free CPU is not late. Each task announces its start to a small actor the driver polls, and the
time is taken on the driver's clock when it hears of it, so node clocks need not agree.

The driver alone retries (Ray's own task retries are off, so every attempt is counted): after a worker or
node death, a timeout, or a Python exception known to be transient, up to ``max_retries`` times; the
attempt number reaches the ledger and the shard manifest. Renderer workers are recycled after
``worker_max_calls`` tasks.

Resume is the same run: records and shards whose manifests and checksums verify are kept, everything else
runs again, and since every seed derives from stable ids the result is byte-identical.
"""

from __future__ import annotations

import contextlib
import dataclasses
import signal
import threading
import time
import uuid
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from factory.core import numerics, stopping
from factory.core.errors import Interrupted
from factory.core.formats import JOB_FORMAT, write_record
from factory.core.hashing import canonical_json
from factory.core.layout import JOB_FILE, PLAN_FILE
from factory.core.locking import DriverLock
from factory.core.progress import progress as progress_on_stderr
from factory.core.provenance import code_version
from factory.core.ray_connect import RayUnavailable, check_address, connect_ray, workers_inherit_pins
from factory.core.spec import ADDED_WITH_EARLIER_BEHAVIOUR, JobSpec
from factory.core.spec_files import spec_differences
from factory.core.storage import OutputError, OutputStore
from factory.generation.gripper_mesh import gripper_collision_mesh
from factory.generation.job_output import JobMismatch, absolute_uri, job_record, plan_objects_json, read_job, read_plan
from factory.generation.job_plan import Plan, make_plan
from factory.generation.ledger import Entry, Ledger
from factory.generation.objects import ObjectSource
from factory.generation.shards import clean_temporaries
from factory.generation.tasks import (
    ObjectOutcome,
    ShardOutcome,
    TaskContext,
    object_task,
    outcome_from_record,
    shard_task,
    valid_object_record,
    valid_shard,
)
from workers.images.rendering import choose_backend

# Exceptions worth another attempt: the same input may succeed when the storage or network recovers.
TRANSIENT = (ConnectionError, TimeoutError, BlockingIOError, InterruptedError)
START_LOG_TIMEOUT_S = 10.0  # the watchdog's wait for the start log's answer
WATCHDOG_INTERVAL_S = 1.0  # how often the watchdog asks the start log
# How often the progress bar's text is rebuilt: each rebuild passes over the whole ledger (some 7,600 entries in
# a full job), and the loop wakes at every task's end.
_DESCRIBE_EVERY_S = 0.5


class JobInterrupted(Interrupted, RuntimeError):
    """Ctrl-C: in-flight tasks were cancelled and the ledger saved; ``factory resume`` continues."""


@dataclass(frozen=True)
class JobResult:
    output_uri: str
    objects: dict[str, int]
    shards: dict[str, int]
    shards_run: int
    shards_reused: int
    datapoints: int
    positives: int
    seconds: float
    datapoints_run: int  # made by this run (not kept from an earlier one): what ``seconds`` produced
    failed: tuple[tuple[str, str], ...]  # (id, reason)
    quarantined: tuple[tuple[str, str], ...]

    @property
    def ok(self) -> bool:
        return not self.failed


def _compared(spec: JobSpec, fmt: int) -> dict[str, Any]:
    """What a refusal compares: the hashed config, with the fields added later at their values (the hash leaves
    them out at their earlier behaviour, which would show as None)."""
    data = spec.data_config(fmt)
    dumped = spec.model_dump(mode="json")
    for section, name, _ in ADDED_WITH_EARLIER_BEHAVIOUR:
        data[section][name] = dumped[section][name]
    return data


def check_output(spec: JobSpec, store: OutputStore, planned: Plan | None = None, progress: bool = False) -> Plan:
    """The plan, after refusing a different job already in the output (read-only; the writability probe aside).

    A job already there keeps its format (job.json's ``format_version``), so its config hash and shard ids stay
    those it was made with; a new job gets the current format. ``planned``: a plan made earlier for the same spec,
    used again when its config hash is that of the format found now (planning 100,000 objects takes a while).
    ``progress``: say on stderr what is being planned, from the first second.
    """
    fmt = JOB_FORMAT
    if store.exists(JOB_FILE):
        existing, old = read_job(store)
        fmt = existing.format_version
        # Storage settings do not change the arrays but must not be mixed within one output either.
        layout = ("format", "compression", "compression_level", "datapoints_per_chunk")
        old_storage = {k: getattr(old.storage, k) for k in layout}
        new_storage = {k: getattr(spec.storage, k) for k in layout}
        if existing.config_hash != spec.config_hash(fmt) or old_storage != new_storage:
            diffs = spec_differences(
                {**_compared(old, fmt), "storage": old_storage}, {**_compared(spec, fmt), "storage": new_storage}
            )
            raise JobMismatch(
                f"{store.uri} holds job {existing.job!r} with a different spec; refusing to mix them. "
                "Differences:\n  " + "\n  ".join(diffs)
            )
    if planned is not None and planned.config_hash == spec.config_hash(fmt):
        plan = planned
    else:
        # Planning 100,000 objects takes about a minute: say so from the first second, in a terminal or a log.
        with progress_on_stderr(TextColumn("{task.description}"), TimeElapsedColumn(), enabled=progress) as bar:
            bar.add_task(f"planning {spec.objects.count:,} {spec.objects.source} objects", total=None)
            plan = make_plan(spec, fmt)
    gripper_collision_mesh(spec)  # a missing gripper mesh, or one that is not the spec's file, is refused here
    store.check_writable()
    return plan


def prepare_output(spec: JobSpec, store: OutputStore, planned: Plan | None = None) -> Plan:
    """Check the output (:func:`check_output`), then write job.json and plan.json; call it under the lock.

    Raises :class:`OutputError`, :class:`JobMismatch` or :class:`factory.generation.objects.SourceError` before
    anything is written.
    """
    plan = check_output(spec, store, planned)
    if not store.exists(JOB_FILE):
        write_record(store, JOB_FILE, job_record(spec))
    if not store.exists(PLAN_FILE):
        write_record(store, PLAN_FILE, plan.record())
    elif plan_objects_json(read_plan(store)) != plan_objects_json(plan.record()):
        raise JobMismatch(
            f"{store.uri}/{PLAN_FILE} lists other objects than this spec makes (the mesh folder changed?)"
        )
    return plan


@dataclass(frozen=True)
class TaskBodies:
    """The functions the driver runs as its two Ray task kinds: :func:`factory.generation.tasks.object_task` and
    :func:`factory.generation.tasks.shard_task` unless a caller gives others with their signatures. The seam for fault
    injection: a hang or an exception must happen inside a worker, where no patch of the driver's modules reaches
    (tests/faults.py wraps the real bodies). Ray ships each by pickling it, so its module must be importable by the
    workers or registered with ``ray.cloudpickle.register_pickle_by_value``."""

    object_body: Callable[[TaskContext, ObjectSource], ObjectOutcome] = object_task
    shard_body: Callable[[TaskContext, str, str, int, int], ShardOutcome] = shard_task


FACTORY_BODIES = TaskBodies()


class _Runner:
    """The scheduling loop of one job run."""

    def __init__(self, spec: JobSpec, store: OutputStore, plan: Plan, progress: bool, bodies: TaskBodies) -> None:
        self.spec, self.store, self.plan, self.bodies = spec, store, plan, bodies
        self.ledger = Ledger(store, spec.name, plan.config_hash)
        self.labels = {o.object_id: o.index for o in plan.objects}
        self.sources = {o.object_id: o for o in plan.objects}
        self.inflight: dict[Any, tuple[str, str, str]] = {}  # ref -> (kind, key, attempt token)
        self.queue_objects: list[str] = []
        self.queue_shards: list[str] = []
        self.shards_run = 0
        self.kept_code: Counter[str] = Counter()  # code version (canonical JSON) → committed shards kept
        self.progress = progress_on_stderr(
            TextColumn("[bold]{task.fields[phase]}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[detail]}"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            enabled=progress,
        )

    @property
    def has_work(self) -> bool:
        """Whether :meth:`scan` queued anything: a finished job's resume needs no Ray."""
        return bool(self.queue_objects or self.queue_shards)

    def attach(self, ray_module) -> None:
        """Set up the Ray side (task kinds, the start log, the task context); before :meth:`run` when there is
        work."""
        self.ray, s, bodies, spec = ray_module, self.spec.scheduler, self.bodies, self.spec
        cpus = int(ray_module.cluster_resources().get("CPU", 1))
        self.max_in_flight = s.max_in_flight or max(2, 2 * cpus)
        common: dict[str, Any] = {
            "num_cpus": s.cpus_per_task,
            "memory": s.memory_per_task_mb * 2**20,
            "max_retries": 0,
        }
        if not workers_inherit_pins(ray_module):
            # Set before the worker imports numpy: the same arithmetic on every node's CPU (factory.core.numerics).
            common["runtime_env"] = {"env_vars": numerics.PORTABLE_ENV}
        self.object_remote = ray_module.remote(_announced(bodies.object_body)).options(**common)
        shard_remote = ray_module.remote(max_calls=s.worker_max_calls)(_announced(bodies.shard_body))
        self.shard_remote = shard_remote.options(**common)
        # Restarted by Ray if its process dies (a worker kill); what it held is then lost (see _watchdog).
        self.start_log = ray_module.remote(num_cpus=0, max_restarts=-1, max_task_retries=-1)(StartLog).remote()
        self.start_log_instance: str | None = None
        self.started: dict[str, float] = {}  # attempt token -> when the driver heard that attempt start
        self.last_drain = float("-inf")
        spec_json = spec.model_dump(mode="json")
        # "auto" is resolved once, here: every worker renders with the same backend, so shards do not depend
        # on which node ran them (a worker that cannot start it fails loudly instead of switching).
        spec_json["render"]["backend"] = choose_backend(spec.render.backend)
        self.ctx = TaskContext(
            spec_json, self.store.uri, ray_module.get_runtime_context().get_job_id(), config_hash=self.plan.config_hash
        )

    # -- bookkeeping -------------------------------------------------------------------------------

    def _add_shards(self, outcome: ObjectOutcome) -> None:
        for shard, pose in outcome.shards:
            entry = self.ledger.shards.setdefault(shard, Entry(object_id=outcome.object_id, pose_index=pose))
            meta = valid_shard(self.store, shard, self.spec.storage.format)
            if meta is not None:
                entry.state, entry.reused = "done", True
                entry.datapoints, entry.positives = meta.datapoints, meta.labels.positive
                self.kept_code[canonical_json(meta.code_version)] += 1
            else:
                entry.state = "planned"
                self.queue_shards.append(shard)

    def scan(self) -> None:
        """Find what is already committed; queue the rest."""
        for source in self.plan.objects:
            entry = self.ledger.objects.setdefault(source.object_id, Entry(object_id=source.object_id))
            meta = valid_object_record(self.store, source.object_id)
            if meta is not None and meta.config_hash == self.plan.config_hash:
                entry.state, entry.reused = "done", True
                self._add_shards(outcome_from_record(meta))
            else:
                self.queue_objects.append(source.object_id)

    # -- submission --------------------------------------------------------------------------------

    def _submit(self, kind: str, key: str) -> None:
        table = self.ledger.objects if kind == "object" else self.ledger.shards
        entry = table[key]
        entry.attempts += 1
        entry.state = "running" if entry.attempts == 1 else "retrying"
        ctx = dataclasses.replace(self.ctx, attempt=entry.attempts)
        # One token per attempt: a late start of a cancelled attempt cannot time its retry.
        token = f"{kind}:{key}:{entry.attempts}"
        if kind == "object":
            ref = self.object_remote.remote(self.start_log, token, ctx, self.sources[key])
        else:
            oid = entry.object_id or ""
            ref = self.shard_remote.remote(self.start_log, token, ctx, oid, key, entry.pose_index, self.labels[oid])
        self.inflight[ref] = (kind, key, token)

    def _fill(self) -> None:
        # Shards first: they finish the objects already analysed and keep the number of records low.
        while len(self.inflight) < self.max_in_flight and (self.queue_shards or self.queue_objects):
            if self.queue_shards:
                self._submit("shard", self.queue_shards.pop(0))
            else:
                self._submit("object", self.queue_objects.pop(0))

    # -- results -----------------------------------------------------------------------------------

    def _fail_or_retry(self, kind: str, key: str, reason: str, retry: bool) -> None:
        table = self.ledger.objects if kind == "object" else self.ledger.shards
        entry = table[key]
        if retry and entry.attempts <= self.spec.scheduler.max_retries:
            entry.state, entry.reason = "retrying", reason
            (self.queue_objects if kind == "object" else self.queue_shards).insert(0, key)
        else:
            entry.state, entry.reason = "failed", reason

    def _collect(self, ref) -> None:
        kind, key, token = self.inflight.pop(ref)
        self.started.pop(token, None)
        ray = self.ray
        try:
            result = ray.get(ref)
        except ray.exceptions.TaskCancelledError:
            self._fail_or_retry(kind, key, "cancelled after the shard timeout", retry=True)
            return
        except ray.exceptions.RayTaskError as exc:
            cause = exc.cause if getattr(exc, "cause", None) is not None else exc
            self._fail_or_retry(kind, key, f"{type(cause).__name__}: {cause}", retry=isinstance(cause, TRANSIENT))
            return
        except ray.exceptions.RayError as exc:  # the worker or its node died
            self._fail_or_retry(kind, key, f"{type(exc).__name__}: {exc}", retry=True)
            return
        if kind == "object":
            self._object_done(key, result)
        else:
            self._shard_done(key, result)

    def _object_done(self, key: str, outcome: ObjectOutcome) -> None:
        entry = self.ledger.objects[key]
        if outcome.quarantine_reason is not None:
            entry.state, entry.reason = "quarantined", outcome.quarantine_reason
            return
        entry.state, entry.reason = "done", None
        self._add_shards(outcome)

    def _shard_done(self, key: str, outcome: ShardOutcome) -> None:
        entry = self.ledger.shards[key]
        entry.state, entry.reason = "done", None
        entry.datapoints, entry.positives = outcome.datapoints, outcome.positives
        self.shards_run += 1

    def _watchdog(self) -> None:
        """Cancel attempts running longer than the shard timeout; asks the start log at most once a second."""
        now = time.monotonic()
        if now - self.last_drain < WATCHDOG_INTERVAL_S:
            return
        self.last_drain = now
        try:
            instance, announced = self.ray.get(self.start_log.drain.remote(), timeout=START_LOG_TIMEOUT_S)
        except self.ray.exceptions.RayError:
            instance, announced = None, []
        if instance is None or instance != (self.start_log_instance or instance):
            # A new (restarted) or unreachable log has lost what it held: every attempt in flight may have started,
            # so it is timed from now rather than never (a hang after node loss must still end).
            announced = [*announced, *(token for _, _, token in self.inflight.values())]
        if instance is not None:
            self.start_log_instance = instance
        for token in announced:
            self.started.setdefault(token, now)
        running = {ref: self.started.get(token) for ref, (_, _, token) in self.inflight.items()}
        for ref in overdue(running, now, self.spec.scheduler.shard_timeout_s):
            self.ray.cancel(ref, force=True)

    # -- the loop ----------------------------------------------------------------------------------

    def _describe(self) -> dict[str, Any]:
        o, s = self.ledger.counts(self.ledger.objects), self.ledger.counts(self.ledger.shards)
        rate = self.ledger.datapoints_made() / max(time.time() - self.ledger.started, 1e-9)  # of this run
        detail = (
            f"objects {o['done']}/{len(self.ledger.objects)} ({o['quarantined']} quarantined)  "
            f"shards failed {s['failed']} retrying {s['retrying']}  "
            f"datapoints {self.ledger.datapoints():,} ({rate:,.0f}/s)"
        )
        total = len(self.plan.objects) + len(self.ledger.shards)
        done = sum(o[k] for k in ("done", "failed", "quarantined")) + s["done"] + s["failed"]
        return {"total": total, "completed": done, "detail": detail}

    def other_code(self) -> str | None:
        """A note when committed shards kept by this run were made by other code than this run's (the config is
        the same, or they would not be kept): their arrays are what that code made, and an audit of the merged
        dataset reports more than one code version. None when every kept shard was made by this code."""
        here = canonical_json(code_version())
        others = {code: n for code, n in self.kept_code.items() if code != here}
        if not others:
            return None
        listed = "; ".join(f"{n:,} by {code}" for code, n in sorted(others.items(), key=lambda kv: -kv[1])[:3])
        return (
            f"note: {sum(others.values()):,} committed shard(s) kept were made by other code ({listed}); this run "
            f"is {here}. The config is the same, so they are kept; `factory audit` of a merge will list the code "
            "versions, and `factory audit --reproduce K` regenerates K shards to compare them byte for byte."
        )

    def run(self) -> None:
        """The loop, after :meth:`scan` (and :meth:`attach` when there is work)."""
        note = self.other_code()
        if note is not None:
            self.progress.console.print(note, markup=False, highlight=False)
        self.ledger.flush(force=True)
        with self.progress:
            bar = self.progress.add_task("", phase=self.spec.name, detail="", total=1)
            described = float("-inf")
            try:
                with _deferred_sigint() as interrupted:
                    while self.inflight or self.queue_objects or self.queue_shards:
                        if interrupted.is_set():
                            raise KeyboardInterrupt  # here, between tasks, not inside whatever Ray was importing
                        self._fill()
                        ready, _ = self.ray.wait(list(self.inflight), num_returns=1, timeout=1.0)
                        for ref in ready:
                            self._collect(ref)
                        self._watchdog()
                        if time.monotonic() - described >= _DESCRIBE_EVERY_S:
                            self.progress.update(bar, **self._describe())
                            described = time.monotonic()
                        self.ledger.flush()
            except KeyboardInterrupt:
                # A polite cancel: forcing worker exits while the core worker is still completing tasks can
                # crash Ray's C++ core on the way out. A local Ray ends its workers at shutdown anyway.
                for ref in self.inflight:
                    try:
                        self.ray.cancel(ref)
                    except Exception:  # noqa: BLE001 - best effort while stopping
                        pass
                for kind, key, _ in self.inflight.values():
                    table = self.ledger.objects if kind == "object" else self.ledger.shards
                    table[key].state = "planned"
                self.ledger.note = f"interrupted ({stopping.stopped_by()}): `factory resume {self.store.uri}` continues"
                self.ledger.flush(force=True)
                raise JobInterrupted(self.ledger.note) from None
            self.progress.update(bar, **self._describe())
        self.ledger.finished = time.time()
        self.ledger.flush(force=True)


class StartLog:
    """The attempts that have started since the driver last asked: each tells it first thing (a Ray actor). Its
    instance id changes when Ray restarts it, so the driver knows when announcements were lost."""

    def __init__(self) -> None:
        self._instance = uuid.uuid4().hex
        self._started: list[str] = []

    def started(self, token: str) -> None:
        self._started.append(token)

    def drain(self) -> tuple[str, list[str]]:
        started, self._started = self._started, []
        return self._instance, started


def _announced(body: Callable[..., Any]) -> Callable[..., Any]:
    """``body`` as a task that first tells ``start_log`` it has started (without waiting for the reply)."""

    def task(start_log, token: str, *args: Any) -> Any:
        start_log.started.remote(token)
        return body(*args)

    # The body's names (Ray names processes and tasks after them), not functools.wraps: Ray checks arguments
    # against the signature inspect finds, which would be the body's through __wrapped__.
    task.__name__, task.__qualname__, task.__doc__ = body.__name__, body.__qualname__, body.__doc__
    return task


def overdue(running: dict[Any, float | None], now: float, limit_s: float | None) -> list[Any]:
    """The tasks started more than ``limit_s`` seconds before ``now`` (None: no limit); a task not yet started
    (None) is never late."""
    if limit_s is None:
        return []
    return [ref for ref, started in running.items() if started is not None and now - started > limit_s]


@contextlib.contextmanager
def _deferred_sigint() -> Iterator[threading.Event]:
    """While the driver loop runs, a first Ctrl-C only sets the yielded event, which the loop checks between
    iterations (at most a second later), so that KeyboardInterrupt never lands inside an import or a Ray call that
    would mangle it; a second Ctrl-C interrupts at once. Outside the main thread signals cannot be handled: nothing
    changes there."""
    event = threading.Event()
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        yield event  # no handler possible, or Ctrl-C ignored on purpose (a background job of a shell): keep it so
        return

    def handler(signum, frame) -> None:
        if event.is_set():
            raise KeyboardInterrupt
        event.set()

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield event
    finally:
        signal.signal(signal.SIGINT, previous)


def _drive(
    spec: JobSpec, store: OutputStore, planned: Plan, address: str | None, progress: bool, bodies: TaskBodies
) -> tuple[_Runner, float]:
    """The driver's work under the output's lock: scan, join Ray, write job.json and plan.json, run; the runner
    (its ledger) and when it started."""
    with DriverLock(store, "factory run/resume"):
        start = time.time()
        started = False
        try:
            runner = _Runner(spec, store, planned, progress, bodies)
            runner.scan()  # read-only: what is committed and verifies is kept
            # Ray before job.json and plan.json: an unreachable or malformed address is refused before they
            # exist, so that a corrected spec is not then refused as "a different job" where nothing ran. With
            # nothing to run, the address is still checked (a mistake is named whatever the output holds), but no
            # Ray is started or joined.
            if runner.has_work:
                ray, started = connect_ray(address or spec.scheduler.address, spec.scheduler.num_cpus)
                runner.attach(ray)
            else:
                check_address(address or spec.scheduler.address)
            prepare_output(spec, store, planned)
            clean_temporaries(store)
            runner.run()
        except KeyboardInterrupt:  # before or after the loop (Ray start-up, shutdown)
            raise JobInterrupted(f"interrupted ({stopping.stopped_by()})") from None
        finally:
            if started:
                ray.shutdown()
    return runner, start


def run_job(
    spec: JobSpec,
    output_uri: str,
    address: str | None = None,
    progress: bool = True,
    bodies: TaskBodies = FACTORY_BODIES,
) -> JobResult:
    """Run (or resume) ``spec`` into ``output_uri``; see the module docstring. ``bodies``: the task functions
    (:class:`TaskBodies`; the factory's own by default).

    The driver holds the output's lock (:mod:`factory.core.locking`) from before it writes anything until it returns:
    a second driver on the same output is refused with :class:`factory.core.locking.OutputLocked`, and the temporaries
    of interrupted writers are cleaned only under the lock.
    """
    store = OutputStore(absolute_uri(output_uri))
    fresh = not store.exists("")
    try:
        # Refusals (another job's output, a bad source) before the lock is written.
        planned = check_output(spec, store, progress=progress)
        runner, start = _drive(spec, store, planned, address, progress, bodies)
    except BaseException:
        if fresh:  # refused before anything was written (Ray unavailable, a bad gripper mesh): no empty folder
            store.remove_empty_root()
        raise
    ledger = runner.ledger
    failed = tuple(
        (k, e.reason or "")
        for table in (ledger.objects, ledger.shards)
        for k, e in table.items()
        if e.state == "failed"
    )
    quarantined = tuple((k, e.reason or "") for k, e in ledger.objects.items() if e.state == "quarantined")
    return JobResult(
        output_uri=store.uri,
        objects=ledger.counts(ledger.objects),
        shards=ledger.counts(ledger.shards),
        shards_run=runner.shards_run,
        shards_reused=sum(1 for e in ledger.shards.values() if e.reused),
        datapoints=ledger.datapoints(),
        positives=ledger.positives(),
        seconds=time.time() - start,
        datapoints_run=ledger.datapoints_made(),
        failed=failed,
        quarantined=quarantined,
    )


__all__ = ["JobInterrupted", "JobResult", "OutputError", "RayUnavailable", "run_job", "spec_differences"]
