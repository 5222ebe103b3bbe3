"""Faults injected inside Ray workers, for tests/test_scheduler_recovery.py.

:func:`faulty` wraps a task body (``factory.generation.tasks.object_task`` or ``shard_task``) so that the task of one
object or shard hangs or raises on chosen calls, and otherwise runs the real body. Each call of that task is noted in a
folder first (:func:`calls`: call number, the attempt number the driver passed, pid, time): what happened inside the
workers, counted there, to check against what the driver recorded.

The workers cannot import this module by name: pytest puts tests/ on the driver's ``sys.path``, but Ray gives its
workers only the driver's working directory and script folder. :func:`ship_by_value` registers the module with
Ray's cloudpickle, so the wrappers and what they call travel to the workers by value.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from factory.generation.objects import ObjectSource
from factory.generation.tasks import TaskContext

# Longer than a watchdog test waits for its job, short enough that a watchdog that never fires fails the test (the
# hung call ends, late, as attempt 1) instead of hanging the session.
HANG_S = 60.0

Fault = Literal["hang", "transient", "error"]


@dataclass(frozen=True)
class Call:
    """One call of the faulty task, as noted inside the worker. ``time``: seconds since the epoch."""

    number: int
    attempt: int
    pid: int
    time: float


def ship_by_value() -> None:
    """Make Ray pickle this module's functions by value (module docstring); call before the first job uses them."""
    import ray.cloudpickle

    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])


def faulty(body: Callable[..., Any], key: str, fault: Fault, on_calls: Collection[int], notes: Path) -> Callable:
    """``body`` with a fault for the task of ``key`` (an object id or a shard id) on its calls numbered ``on_calls``
    (1 = first), counted in ``notes`` (a folder, made here): ``hang`` sleeps :data:`HANG_S` before running the body,
    ``transient`` raises ConnectionError (which the scheduler retries), ``error`` raises ValueError (which it does
    not). Wrappers compose: ``faulty(faulty(shard_task, a, ...), b, ...)`` injects into two tasks."""
    notes.mkdir(parents=True, exist_ok=True)
    chosen = frozenset(on_calls)

    def wrapper(ctx: TaskContext, *args: Any) -> Any:
        if _task_key(args) == key:
            number = _note(notes, ctx.attempt)
            if number in chosen:
                _inject(fault, key, number)
        return body(ctx, *args)

    # Ray names the task after the body (scheduler._announced); Ray checks arguments against (ctx, *args).
    wrapper.__name__ = wrapper.__qualname__ = f"faulty_{body.__name__}"
    return wrapper


def calls(notes: Path) -> list[Call]:
    """The calls noted in ``notes``, in order."""
    found = [Call(**json.loads(p.read_text())) for p in notes.glob("*.json")]
    return sorted(found, key=lambda c: c.number)


def _task_key(args: tuple[Any, ...]) -> str:
    """The object id of an object task's arguments (source,), the shard id of a shard task's (object, shard, …)."""
    return args[0].object_id if isinstance(args[0], ObjectSource) else args[1]


def _note(notes: Path, attempt: int) -> int:
    """Note a call (the next number not yet taken: attempts of one task never overlap) and return its number."""
    number = len(list(notes.glob("*.json"))) + 1
    with open(notes / f"{number}.json", "x") as f:  # "x": a second writer of one number fails loudly
        json.dump({"number": number, "attempt": attempt, "pid": os.getpid(), "time": time.time()}, f)
    return number


def _inject(fault: Fault, key: str, number: int) -> None:
    if fault == "hang":
        time.sleep(HANG_S)
    elif fault == "transient":
        raise ConnectionError(f"injected: {key} lost its storage connection (call {number})")
    else:
        raise ValueError(f"injected: {key} is broken (call {number})")
