"""One driver per output: a lock file with its owner and a heartbeat, on local folders and fsspec stores.

A job output (``factory run``/``resume``), a dataset being merged and a training run folder each have one driver at
a time. The driver holds ``.lock.json`` in the folder's root::

    {"token": …, "command": "factory run", "host": …, "pid": …, "pid_start": …, "started": …, "heartbeat": …}

and rewrites ``heartbeat`` (seconds since the epoch) every ``heartbeat_s``. Another driver is refused with the
owner's details (:class:`OutputLocked`), unless the lock is stale: its owner ran in this process space (the same
host, boot and PID namespace) and that process is gone (or the pid now belongs to a process started later), or its
heartbeat is older than ``stale_after_s`` (an owner elsewhere that died). A stale lock is taken over. A driver whose
lock is taken over (it was judged dead, e.g. frozen past ``stale_after_s``) is stopped: its heartbeat interrupts the
main thread and the ``with`` block raises :class:`LockLost`, so two drivers never both write the output.

Locally the lock is written whole to a temporary file and hard-linked to its name (``link`` fails if the name
exists: one creator wins, and no reader ever sees a lock half-written), and a stale one is removed only by the
driver that holds ``<lock>.takeover`` (also created exclusively), after judging it stale again, so two drivers never
both hold it. An object store has no exclusive create: there
the lock object is written when absent, read back after ``settle_s`` and kept only if it still holds our token (the
last writer wins and the loser is refused); two drivers starting within the same fraction of a second on one
object store are not fully excluded, which the cluster guide says.
"""

from __future__ import annotations

import _thread
import ctypes
import json
import os
import signal
import socket
import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from factory.core.layout import LOCK_FILE
from factory.core.storage import OutputError, OutputStore

HEARTBEAT_S = 15.0
STALE_AFTER_S = 120.0
TAKEOVER_WAIT_S = 10.0  # how long a driver waits for another one's takeover of a stale lock


class OutputLocked(OutputError):
    """Another live driver holds the output; the message names it (command, host, pid, start, heartbeat)."""


class LockLost(OutputError):
    """This driver's lock was taken over by another (it was judged dead); it stopped without writing more."""


#: A heartbeat stamped further than this ahead of this host's clock comes from a host whose clock runs ahead.
CLOCK_SKEW_S = 5.0


def _boot_id() -> str | None:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip() or None
    except OSError:
        return None


def _pid_namespace() -> int | None:
    try:
        return os.stat("/proc/self/ns/pid").st_ino
    except OSError:
        return None


@dataclass(frozen=True)
class LockOwner:
    token: str
    command: str
    host: str
    pid: int
    pid_start: int | None  # the process's start time in clock ticks since boot (Linux), to catch a reused pid
    started: float
    heartbeat: float
    # The pid means something only in its process space: the host's boot and the PID namespace (a container).
    # Locks written before these fields existed have None and are judged on the host name alone.
    boot_id: str | None = None
    pid_ns: int | None = None

    def describe(self, now: float | None = None) -> str:
        now = time.time() if now is None else now
        started = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(self.started))
        ahead = self.heartbeat - now
        beat = (
            f"heartbeat stamped {ahead:.0f} s ahead of this host's clock (the clocks differ)"
            if ahead > CLOCK_SKEW_S
            else f"last heartbeat {max(now - self.heartbeat, 0):.0f} s ago"
        )
        where = "" if in_this_process_space(self) else " (another process space: judged by its heartbeat)"
        return f"{self.command!r} on host {self.host}, pid {self.pid}{where}, started {started}, {beat}"


_TYPES: dict[str, tuple[type, ...]] = {
    "token": (str,),
    "command": (str,),
    "host": (str,),
    "pid": (int,),
    "pid_start": (int, type(None)),
    "started": (int, float),
    "heartbeat": (int, float),
    "boot_id": (str, type(None)),
    "pid_ns": (int, type(None)),
}


def in_this_process_space(owner: LockOwner) -> bool:
    """Whether ``owner``'s pid can be looked up here: same host name, boot and PID namespace."""
    if owner.host != socket.gethostname():
        return False
    if owner.boot_id is not None and owner.boot_id != _boot_id():
        return False
    return owner.pid_ns is None or owner.pid_ns == _pid_namespace()


def _pid_start(pid: int) -> int | None:
    """Field 22 of /proc/PID/stat (start time in clock ticks); None where /proc has no such process or field."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return int(stat.rsplit(")", 1)[1].split()[19])
    except (OSError, ValueError, IndexError):
        return None


def _alive(pid: int, pid_start: int | None) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # exists, another user's
    if pid_start is not None:
        now = _pid_start(pid)
        if now is not None and now != pid_start:
            return False  # the pid was reused by a later process
    return True


def read_lock(store: OutputStore, name: str = LOCK_FILE) -> tuple[LockOwner | None, str | None]:
    """(owner, None) for a readable lock, (None, None) when there is none, (None, why) when it is damaged."""
    try:
        raw = store.read_bytes(name)
    except FileNotFoundError:
        return None, None
    except OutputError as exc:
        return None, "is a directory, not a lock file" if "directory" in exc.reason else exc.reason
    except OSError as exc:
        return None, f"cannot be read ({exc.strerror or exc})"
    try:
        data = json.loads(raw)
    except ValueError:
        return None, "is not JSON"
    if not isinstance(data, dict):
        return None, "is not a JSON object"
    missing = [f.name for f in fields(LockOwner) if f.name not in data and f.name not in ("boot_id", "pid_ns")]
    if missing:
        return None, f"lacks {', '.join(missing)}"
    for key, types in _TYPES.items():
        value = data.get(key)
        if not isinstance(value, types) or isinstance(value, bool):
            return None, f"has {key} = {value!r} (expected {' or '.join(t.__name__ for t in types)})"
    return LockOwner(**{k: data.get(k) for k in _TYPES}), None  # type: ignore[arg-type]  # checked just above


def read_owner(store: OutputStore, name: str = LOCK_FILE) -> LockOwner | None:
    """The owner recorded in the store's lock, or None when there is no lock or it is damaged."""
    return read_lock(store, name)[0]


def written_at(store: OutputStore, name: str = LOCK_FILE) -> float | None:
    """When the storage last wrote the lock file (its modification time), where the store can tell."""
    try:
        return os.stat(store.local_path(name)).st_mtime if store.is_local else None
    except OSError:
        return None


def heartbeat_age(owner: LockOwner, now: float | None = None, written: float | None = None) -> float:
    """Seconds since ``owner``'s last heartbeat. A heartbeat stamped ahead of this host's clock (the owner's host
    runs fast) says nothing here, so the lock file's modification time ``written`` is used instead when known."""
    now = time.time() if now is None else now
    if owner.heartbeat - now > CLOCK_SKEW_S and written is not None:
        return max(now - written, 0.0)
    return max(now - owner.heartbeat, 0.0)


def is_stale(
    owner: LockOwner, stale_after_s: float = STALE_AFTER_S, now: float | None = None, written: float | None = None
) -> bool:
    """Whether ``owner``'s driver is gone: dead in this process space, or silent for ``stale_after_s``."""
    if in_this_process_space(owner) and not _alive(owner.pid, owner.pid_start):
        return True
    return heartbeat_age(owner, now, written) > stale_after_s


class DriverLock:
    """The lock of one output for one driver; use as a context manager, or :meth:`acquire` / :meth:`release`.

    Parameters
    ----------
    store : OutputStore
        The output (its root must be creatable).
    command : str
        What holds it, for the refusal message (e.g. ``"factory run"``).
    heartbeat_s, stale_after_s : float
        How often the heartbeat is rewritten, and after how long without one a lock is stale.
    settle_s : float
        Object stores only: the wait before reading the lock back.
    name : str
        The lock file's name in the store's root (:data:`LOCK_FILE`; a merge locks ``.<dataset>.lock.json`` in
        the folder that will hold the dataset, which does not exist yet).
    """

    def __init__(
        self,
        store: OutputStore,
        command: str,
        heartbeat_s: float = HEARTBEAT_S,
        stale_after_s: float = STALE_AFTER_S,
        settle_s: float = 0.5,
        name: str = LOCK_FILE,
    ) -> None:
        if heartbeat_s <= 0 or stale_after_s <= heartbeat_s:
            raise ValueError(f"need 0 < heartbeat_s < stale_after_s, got {heartbeat_s}, {stale_after_s}")
        self.store, self.command = store, command
        self.heartbeat_s, self.stale_after_s, self.settle_s = heartbeat_s, stale_after_s, settle_s
        self.name = name
        self.owner: LockOwner | None = None
        self.took_over: LockOwner | None = None  # the stale owner this lock replaced, if any
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.lost: LockOwner | None = None  # who holds the lock after this driver lost it (None: removed)
        self.lost_at: float | None = None

    # -- acquiring ------------------------------------------------------------------------------------------

    def acquire(self) -> DriverLock:
        """Take the lock or raise :class:`OutputLocked` naming its live owner; starts the heartbeat."""
        if self.owner is not None:
            raise RuntimeError("lock already held")
        now = time.time()
        pid = os.getpid()
        mine = LockOwner(
            uuid.uuid4().hex,
            self.command,
            socket.gethostname(),
            pid,
            _pid_start(pid),
            now,
            now,
            _boot_id(),
            _pid_namespace(),
        )
        self.store.check_writable()
        deadline = time.monotonic() + TAKEOVER_WAIT_S
        while True:
            if self._create(mine):
                self.owner = mine
                break
            self._refuse_if_live()
            if self._take_over(mine):
                self.owner = mine
                break
            if time.monotonic() > deadline:
                raise OutputLocked(
                    self.store.uri, "could not take over its stale lock (another driver keeps taking it)"
                )
            time.sleep(0.02)
        self._thread = threading.Thread(target=self._beat, name=f"lock-heartbeat {self.store.uri}", daemon=True)
        self._thread.start()
        return self

    def _refuse_if_live(self) -> None:
        """Raise :class:`OutputLocked` unless the lock that is there may be taken over (stale, or damaged and
        not rewritten for ``stale_after_s``: a live driver rewrites its lock at every heartbeat)."""
        current, damage = read_lock(self.store, self.name)
        written = written_at(self.store, self.name)
        path = f"{self.store.uri}/{self.name}"
        if damage == "is a directory, not a lock file":
            raise OutputLocked(self.store.uri, f"{path} {damage}; no driver makes one: remove it and try again")
        if damage is not None:
            age = None if written is None else time.time() - written
            if age is None or age <= self.stale_after_s:
                raise OutputLocked(
                    self.store.uri,
                    f"its lock {path} {damage}, and was written "
                    + ("at an unknown time" if age is None else f"{age:.0f} s ago")
                    + f"; a live driver would have rewritten it whole, so it is taken over once it is "
                    f"{self.stale_after_s:.0f} s old",
                )
            return
        if current is not None and not is_stale(current, self.stale_after_s, written=written):
            raise OutputLocked(
                self.store.uri,
                f"in use by another driver: {current.describe()}. Wait for it to finish or stop it; "
                f"a lock whose driver died is taken over (at once in the same process space, after "
                f"{self.stale_after_s:.0f} s without a heartbeat elsewhere)",
            )

    def _create(self, owner: LockOwner) -> bool:
        data = _encode(owner)
        if self.store.is_local:
            # Whole before visible: write a private file, then link it to the lock's name (fails if it exists).
            target = self.store.local_path(self.name)
            private = f"{target}.{owner.token}.new"
            with open(private, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            try:
                os.link(private, target)
            except FileExistsError:
                return False
            finally:
                os.remove(private)
            return True
        if self.store.exists(self.name):
            return False
        self.store.write_bytes_atomic(self.name, data)
        time.sleep(self.settle_s)  # let a concurrent writer's PUT land, then see who won
        current = read_owner(self.store, self.name)
        return current is not None and current.token == owner.token

    def _take_over(self, mine: LockOwner) -> bool:
        """Replace a stale lock with ours; False when another driver is doing so, or took the lock first.

        Locally only the driver that creates ``<lock>.takeover`` exclusively may remove the stale lock, and it judges
        the lock again after creating it, so a fresh lock that another taker has just written is never removed. A
        takeover file older than :data:`TAKEOVER_WAIT_S` (its driver died mid-takeover) is cleared.
        """
        if not self.store.is_local:
            try:
                self._refuse_if_live()
            except OutputLocked:
                return False
            current = read_owner(self.store, self.name)
            self.store.remove(self.name)
            self.took_over = current
            return self._create(mine)
        with self._mutex() as held:
            if not held:
                return False
            try:
                self._refuse_if_live()  # judged again under the mutex
            except OutputLocked:
                return False  # taken meanwhile by a live driver: the caller refuses
            current = read_owner(self.store, self.name)
            try:
                os.remove(self.store.local_path(self.name))
            except FileNotFoundError:
                pass
            self.took_over = current
            return self._create(mine)

    @contextmanager
    def _mutex(self) -> Iterator[bool]:
        """``<lock>.takeover``, created exclusively (a local store): yields whether this driver holds it. Taking
        over a lock and a heartbeat's check-then-rewrite both happen under it, so that a heartbeat never rewrites
        a lock another driver has just taken. One older than :data:`TAKEOVER_WAIT_S` (its driver died holding it)
        is cleared, and not held."""
        mutex = self.store.local_path(f"{self.name}.takeover")
        try:
            os.close(os.open(mutex, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644))
        except FileExistsError:
            try:
                if time.time() - os.path.getmtime(mutex) > TAKEOVER_WAIT_S:
                    os.remove(mutex)
            except FileNotFoundError:
                pass
            yield False
            return
        try:
            yield True
        finally:
            os.remove(mutex)

    # -- holding ---------------------------------------------------------------------------------------------

    def _beat(self) -> None:
        while not self._stop.wait(self.heartbeat_s):
            owner = self.owner
            if owner is None:
                return
            with self._mutex() if self.store.is_local else nullcontext(True) as held:
                if not held:
                    continue  # another driver is judging the lock: look again at the next beat
                current, damage = read_lock(self.store, self.name)
                if damage is None and (current is None or current.token != owner.token):
                    # Taken over by another driver (it judged us dead), or removed: never overwrite its lock,
                    # and stop this driver before it writes anything more.
                    self.lost = current
                    self.lost_at = time.time()
                    _interrupt_main()
                    return
                self.owner = LockOwner(**{**asdict(owner), "heartbeat": time.time()})
                try:
                    self.store.write_bytes_atomic(self.name, _encode(self.owner))
                except OutputError:
                    continue  # a full disk or a flaky store: try again at the next beat

    def holds(self) -> bool:
        """Whether the lock file still carries this driver's token."""
        current = read_owner(self.store, self.name)
        return self.owner is not None and current is not None and current.token == self.owner.token

    def release(self) -> None:
        """Stop the heartbeat and remove the lock if it is still ours."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        if self.owner is not None and self.holds():
            self.store.remove(self.name)
        self.owner = None

    def __enter__(self) -> DriverLock:
        return self.acquire()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: object) -> None:
        lost_at = self.lost_at
        self.release()
        if lost_at is not None and (exc_type is None or issubclass(exc_type, KeyboardInterrupt)):
            now = self.lost.describe() if self.lost is not None else "nobody: the lock file was removed"
            raise LockLost(
                self.store.uri,
                f"this driver lost its lock (held now by {now}) and stopped so that two drivers never write the "
                "output; what it committed before stays, and `resume` continues from there",
            ) from exc


def _interrupt_main() -> None:
    """KeyboardInterrupt in the main thread, as a Ctrl-C there would raise it (through its SIGINT handler, the
    driver loop's deferred one included). Where SIGINT is ignored or left to the OS (a job started with ``&`` or
    ``nohup``: a shell starts it with SIGINT ignored), there is no handler to call and ``interrupt_main`` does
    nothing, so the exception is raised in the main thread directly, at its next bytecode."""
    handler = signal.getsignal(signal.SIGINT)
    if callable(handler):
        _thread.interrupt_main()
        return
    ctypes.pythonapi.PyThreadState_SetAsyncExc(
        ctypes.c_ulong(threading.main_thread().ident or 0), ctypes.py_object(KeyboardInterrupt)
    )


def _encode(owner: LockOwner) -> bytes:
    return (json.dumps(asdict(owner), sort_keys=True, indent=2) + "\n").encode("utf-8")


def lock_state(store: OutputStore, stale_after_s: float = STALE_AFTER_S) -> dict[str, Any] | None:
    """For ``factory status``: None without a lock, else the owner and whether its driver looks alive."""
    owner, damage = read_lock(store)
    if damage is not None:
        return {"damaged": damage, "alive": None}
    if owner is None:
        return None
    return {**asdict(owner), "alive": not is_stale(owner, stale_after_s, written=written_at(store))}


def folder_lock(path: str | Path, command: str) -> DriverLock:
    """A :class:`DriverLock` on a local folder (created when the lock is taken)."""
    return DriverLock(OutputStore(str(Path(path).resolve())), command)


def target_lock(target: str | Path, command: str) -> DriverLock:
    """A :class:`DriverLock` for a folder that does not exist yet: ``.<name>.lock.json`` beside it."""
    target = Path(target).resolve()
    return DriverLock(OutputStore(str(target.parent)), command, name=f".{target.name}.lock.json")
