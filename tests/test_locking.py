"""One driver per output: the lock, its heartbeat and takeover, and the commands it guards."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from factory.cli import cli
from factory.core.layout import LOCK_FILE
from factory.core.locking import (
    DriverLock,
    LockLost,
    OutputLocked,
    folder_lock,
    lock_state,
    read_lock,
    read_owner,
    target_lock,
)
from factory.core.storage import OutputStore


def dead_pid() -> int:
    """The pid of a process that has exited (and been reaped)."""
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    return int(proc.stdout)


def write_lock(store: OutputStore, **fields) -> None:
    now = time.time()
    owner = {"token": "t0", "command": "factory run", "host": socket.gethostname(), "pid": 1, "pid_start": None}
    owner.update({"started": now, "heartbeat": now, **fields})
    store.check_writable()
    store.write_bytes_atomic(LOCK_FILE, json.dumps(owner).encode())


def test_a_second_driver_is_refused_with_the_owners_details(tmp_path: Path) -> None:
    store = OutputStore(str(tmp_path / "out"))
    taken = time.time()
    with DriverLock(store, "factory run"):
        with pytest.raises(OutputLocked) as info:
            DriverLock(store, "factory resume").acquire()
        message = str(info.value)
        assert "'factory run'" in message and socket.gethostname() in message
        assert f"pid {os.getpid()}" in message
        # The heartbeat's age, at most the time since the lock was taken (a loaded machine may take seconds).
        age = re.search(r"last heartbeat (\d+) s ago", message)
        assert age is not None and int(age[1]) <= math.ceil(time.time() - taken)
    assert not store.exists(LOCK_FILE)  # released
    DriverLock(store, "again").acquire().release()


def test_a_dead_drivers_lock_is_taken_over(tmp_path: Path) -> None:
    store = OutputStore(str(tmp_path / "out"))
    write_lock(store, pid=dead_pid())
    lock = DriverLock(store, "factory resume").acquire()
    try:
        assert lock.took_over is not None and lock.took_over.token == "t0"
        assert read_owner(store).token == lock.owner.token
    finally:
        lock.release()


def test_heartbeat_decides_for_drivers_on_other_hosts(tmp_path: Path) -> None:
    store = OutputStore(str(tmp_path / "out"))
    write_lock(store, host="elsewhere", pid=12345, heartbeat=time.time())  # fresh: 60 s from stale
    with pytest.raises(OutputLocked, match="on host elsewhere"):
        DriverLock(store, "x", heartbeat_s=1, stale_after_s=60).acquire()
    write_lock(store, host="elsewhere", pid=12345, heartbeat=time.time() - 120)
    with DriverLock(store, "x", heartbeat_s=1, stale_after_s=60) as lock:
        assert lock.took_over.host == "elsewhere"


@pytest.mark.parametrize("sigint", [signal.default_int_handler, signal.SIG_IGN], ids=["ctrl-c", "ignored"])
def test_the_heartbeat_advances_and_a_driver_that_loses_its_lock_stops(tmp_path: Path, sigint) -> None:
    """Also where SIGINT is ignored, as a shell starts a job with ``&`` or ``nohup``: the driver stops all the same."""
    previous = signal.signal(signal.SIGINT, sigint)
    try:
        _lose_the_lock(tmp_path)
    finally:
        signal.signal(signal.SIGINT, previous)


def _lose_the_lock(tmp_path: Path) -> None:
    store = OutputStore(str(tmp_path / "out"))
    with pytest.raises(LockLost, match="lost its lock"):
        with DriverLock(store, "x", heartbeat_s=0.1, stale_after_s=10):
            first = read_owner(store).heartbeat
            # Waited for, not timed: a loaded machine may hold the heartbeat thread back for a while.
            deadline = time.monotonic() + 60
            while read_owner(store).heartbeat <= first and time.monotonic() < deadline:
                time.sleep(0.05)
            assert read_owner(store).heartbeat > first
            # Another driver took it over (it judged us dead), as a taker does: under the takeover mutex, so that
            # no heartbeat is between its check and its rewrite.
            mutex = tmp_path / "out" / f"{LOCK_FILE}.takeover"
            while True:
                try:
                    mutex.touch(exist_ok=False)
                    break
                except FileExistsError:
                    time.sleep(0.01)
            write_lock(store, token="someone-else", pid=dead_pid())
            mutex.unlink()
            # The heartbeat interrupts the main thread as a Ctrl-C does: between two bytecodes, so a driver
            # notices within its loop's wake-up (a second), not inside one long sleep.
            for _ in range(1000):
                time.sleep(0.01)
            pytest.fail("a driver that lost its lock kept running")
    assert read_owner(store).token == "someone-else"  # not overwritten, not removed


def test_only_one_of_many_takers_wins_a_stale_lock(tmp_path: Path) -> None:
    store = OutputStore(str(tmp_path / "out"))
    write_lock(store, pid=dead_pid())
    won, refused = [], []

    def take() -> None:
        lock = DriverLock(store, "racer")
        try:
            won.append(lock.acquire())
        except OutputLocked:
            refused.append(lock)

    threads = [threading.Thread(target=take) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(won) == 1 and len(refused) == 7
    assert read_owner(store).token == won[0].owner.token
    won[0].release()


def test_object_store_lock(tmp_path: Path) -> None:
    store = OutputStore("memory://locks/job")
    with DriverLock(store, "factory run", settle_s=0.01):
        with pytest.raises(OutputLocked, match="in use by another driver: 'factory run' on host "):
            DriverLock(store, "factory run", settle_s=0.01).acquire()
    assert not store.exists(LOCK_FILE)


def test_run_and_resume_refuse_a_locked_output_and_keep_its_temporaries(tiny_job: Path, tmp_path: Path) -> None:
    from conftest import TINY_JOB

    from factory.core.layout import TMP_DIR
    from factory.core.spec import parse_spec
    from factory.generation.scheduler import run_job

    store = OutputStore(str(tiny_job))
    store.write_bytes_atomic(f"{TMP_DIR}/in-flight.partial", b"a running task's shard")
    try:
        with DriverLock(store, "factory run"):
            with pytest.raises(OutputLocked, match="in use by another driver"):
                run_job(parse_spec(TINY_JOB), str(tiny_job), progress=False)
            result = CliRunner().invoke(cli, ["resume", str(tiny_job)])
            assert result.exit_code == 1 and "in use by another driver" in result.output
            assert store.exists(f"{TMP_DIR}/in-flight.partial")  # not cleaned: it is the running driver's
            status = CliRunner().invoke(cli, ["status", str(tiny_job)])
            assert "running: 'factory run' on host" in status.output and f"pid {os.getpid()}," in status.output
            as_json = json.loads(CliRunner().invoke(cli, ["status", str(tiny_job), "--json"]).output)
            assert as_json["driver"]["alive"] is True
    finally:
        store.remove(f"{TMP_DIR}/in-flight.partial")
    assert "finished" in CliRunner().invoke(cli, ["status", str(tiny_job)]).output


def test_status_tells_a_stopped_job_from_a_running_one(tmp_path: Path) -> None:
    out = tmp_path / "job"
    store = OutputStore(str(out))
    now = time.time()
    store.check_writable()
    store.write_json_atomic(
        "ledger.json",
        {
            "job": "j",
            "config_hash": "c" * 64,
            "started": now - 10,
            "updated": now,
            "finished": None,
            "note": "",
            "totals": {"objects": {"done": 1}, "shards": {"done": 1}, "datapoints": 10, "positives": 2},
            "objects": {},
            "shards": {},
        },
    )
    write_lock(store, pid=dead_pid())
    result = CliRunner().invoke(cli, ["status", str(out)])
    assert "stopped: its driver" in result.output and "is gone" in result.output, result.output
    assert lock_state(store)["alive"] is False


def test_status_of_a_job_in_its_first_seconds_says_it_is_starting(tmp_path: Path) -> None:
    """Before the ledger (Ray starting, the plan being written) a live driver's lock is there: not 'no job'."""
    store = OutputStore(str(tmp_path / "job"))
    write_lock(store, pid=os.getpid())
    result = CliRunner().invoke(cli, ["status", str(tmp_path / "job")])
    assert result.exit_code == 4 and "no ledger.json yet: a job is starting there ('factory run'" in result.output
    store.remove(LOCK_FILE)
    result = CliRunner().invoke(cli, ["status", str(tmp_path / "job")])
    assert result.exit_code == 4 and "(no job has started there)" in result.output


def test_merge_refuses_a_running_job_and_a_dataset_folder_being_merged(tiny_job: Path, tmp_path: Path) -> None:
    from factory.datasets.merge import MergeError, merge_job

    with DriverLock(OutputStore(str(tiny_job)), "factory run"):
        with pytest.raises(MergeError, match="still running"):
            merge_job(str(tiny_job), tmp_path / "ds", progress=False)
    with target_lock(tmp_path / "ds", "factory merge"):
        with pytest.raises(OutputLocked, match="'factory merge'"):
            merge_job(str(tiny_job), tmp_path / "ds", progress=False)
    assert not (tmp_path / "ds").exists()


def test_a_training_run_has_one_driver(separable_dataset: Path, tmp_path: Path) -> None:
    from factory.training.loop import train
    from factory.training.spec import default_train_spec

    run = tmp_path / "run"
    with folder_lock(run, "factory train"):
        # A live run that has written train.json but no checkpoint yet: refused as locked, never told to remove it.
        (run / "train.json").write_text("{}")
        with pytest.raises(OutputLocked, match="'factory train'") as info:
            train(
                separable_dataset,
                run,
                default_train_spec(max_steps=1, num_workers=0, model={"variant": "head"}),
                progress=False,
            )
        assert "remove" not in str(info.value)


def test_no_reader_ever_sees_a_lock_half_written(tmp_path: Path) -> None:
    store = OutputStore(str(tmp_path / "out"))
    store.check_writable()
    damaged: list[str] = []
    stop = threading.Event()

    def watch() -> None:
        while not stop.is_set():
            _, damage = read_lock(store)
            if damage is not None:
                damaged.append(damage)

    watcher = threading.Thread(target=watch)
    watcher.start()
    try:
        for _ in range(200):
            DriverLock(store, "x").acquire().release()
    finally:
        stop.set()
        watcher.join()
    assert damaged == []


@pytest.mark.parametrize("other", [{"pid_ns": 1}, {"boot_id": "another-boot"}])
def test_a_live_driver_in_another_process_space_is_judged_by_its_heartbeat(tmp_path: Path, other: dict) -> None:
    store = OutputStore(str(tmp_path / "out"))
    # Same host name, a pid that is not alive here: in another PID namespace (a container) or boot, it may be.
    write_lock(store, pid=dead_pid(), **other)
    with pytest.raises(OutputLocked, match="another process space"):
        DriverLock(store, "factory resume").acquire()
    write_lock(store, pid=dead_pid(), heartbeat=time.time() - 1000, **other)
    DriverLock(store, "factory resume").acquire().release()


def test_damaged_locks_get_a_clear_answer(tmp_path: Path) -> None:
    import os

    store = OutputStore(str(tmp_path / "out"))
    write_lock(store, pid="not a pid")
    with pytest.raises(OutputLocked, match=r"has pid = 'not a pid'.*taken over once it is 120 s old"):
        DriverLock(store, "x").acquire()
    old = time.time() - 1000  # not rewritten for longer than a live driver's heartbeat: no driver holds it
    os.utime(store.local_path(LOCK_FILE), (old, old))
    DriverLock(store, "x").acquire().release()
    Path(store.local_path(LOCK_FILE)).mkdir()
    with pytest.raises(OutputLocked, match="is a directory, not a lock file; no driver makes one"):
        DriverLock(store, "x").acquire()


def test_a_heartbeat_from_a_clock_ahead_is_judged_by_when_the_lock_was_written(tmp_path: Path) -> None:
    import os

    store = OutputStore(str(tmp_path / "out"))
    write_lock(store, host="elsewhere", heartbeat=time.time() + 3600)
    with pytest.raises(OutputLocked, match="ahead of this host's clock"):
        DriverLock(store, "x").acquire()
    old = time.time() - 1000
    os.utime(store.local_path(LOCK_FILE), (old, old))  # its host stopped writing it long ago
    lock = DriverLock(store, "x").acquire()
    assert lock.took_over is not None and lock.took_over.host == "elsewhere"
    lock.release()


@pytest.mark.parametrize("kind", ["fifo", "directory"])
def test_status_names_a_ledger_that_is_no_file_instead_of_hanging(tmp_path: Path, kind: str) -> None:
    out = tmp_path / "out"
    out.mkdir()
    ledger = out / "ledger.json"
    os.mkfifo(ledger) if kind == "fifo" else ledger.mkdir()
    proc = subprocess.run(
        [sys.executable, "-m", "factory", "status", str(out)], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode != 0
    said = "is not a regular file" if kind == "fifo" else "is a directory, not a file"
    assert said in proc.stderr and "ledger.json" in proc.stderr and "Traceback" not in proc.stderr
