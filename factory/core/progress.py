"""Progress on stderr for every long command: a live bar on a terminal; elsewhere (a log file, ``ray job logs``,
``kubectl logs -f``), where a bar would show nothing until the end, a plain line per task when it starts, every
:data:`LOG_INTERVAL_S` seconds (``$GRASP_FACTORY_LOG_INTERVAL_S``) and when it ends: done of total, percent,
rate, time left and the task's detail. ``enabled=False`` (``--no-progress``) prints neither."""

from __future__ import annotations

import os
import threading
from typing import Any

from rich.console import Console
from rich.progress import Progress, ProgressColumn, Task
from rich.text import Text

LOG_INTERVAL_S = 30.0
LOG_INTERVAL_ENV = "GRASP_FACTORY_LOG_INTERVAL_S"


def log_interval_s() -> float:
    """Seconds between two log lines of a task: ``$GRASP_FACTORY_LOG_INTERVAL_S`` when set (a positive number),
    else :data:`LOG_INTERVAL_S`."""
    try:
        value = float(os.environ.get(LOG_INTERVAL_ENV, LOG_INTERVAL_S))
    except ValueError:
        return LOG_INTERVAL_S
    return value if value > 0 else LOG_INTERVAL_S


def _duration(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def log_line(task: Task) -> str:
    """One task's state as a plain line, e.g. ``merge 120/400 (30%) 3.5/s, 1:20 left, 0:00:34 elapsed``."""
    name = Text.from_markup(str(task.fields.get("phase") or task.description)).plain.strip() or "progress"
    done = f"{int(task.completed):,}"
    if task.total:
        parts = [f"{name} {done}/{int(task.total):,} ({task.percentage:.0f}%)"]
    else:  # no total: a count where there is one, else the name alone (a step of unknown length)
        parts = [f"{name} {done}" if task.completed else name]
    if task.speed:
        parts.append(f"{task.speed:,.3g}/s")
    if task.time_remaining is not None and not task.finished:
        parts.append(f"{_duration(task.time_remaining)} left")
    if task.elapsed is not None:
        parts.append(f"{_duration(task.elapsed)} elapsed")
    detail = task.fields.get("detail") or task.fields.get("info")
    line = ", ".join(parts)
    return f"{line}  {Text.from_markup(str(detail)).plain}" if detail else line


class LoggedProgress(Progress):
    """A rich ``Progress`` that, on a console that is not a terminal, prints :func:`log_line` of each visible task
    when it is added, every ``interval_s`` and when the progress stops, instead of drawing a bar."""

    def __init__(self, *columns: str | ProgressColumn, enabled: bool, console: Console, interval_s: float) -> None:
        self.logging = enabled and not console.is_terminal
        super().__init__(*columns, console=console, disable=not enabled or self.logging)
        self.interval_s = interval_s
        self._halt = threading.Event()
        self._thread: threading.Thread | None = None

    def add_task(self, *args: Any, **kwargs: Any) -> Any:
        task_id = super().add_task(*args, **kwargs)
        if self.logging and kwargs.get("visible", True):
            self._print(self._tasks[task_id])
        return task_id

    def start(self) -> None:
        super().start()
        if self.logging and self._thread is None:
            self._halt.clear()
            self._thread = threading.Thread(target=self._every_interval, name="progress-log", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        if self._thread is not None:
            self._halt.set()
            self._thread.join()
            self._thread = None
            for task in self.tasks:
                if task.visible:
                    self._print(task)
        super().stop()

    def _every_interval(self) -> None:
        while not self._halt.wait(self.interval_s):
            for task in self.tasks:
                if task.visible:
                    self._print(task)

    def _print(self, task: Task) -> None:
        self.console.print(log_line(task), markup=False, highlight=False, soft_wrap=True)


def progress(*columns: str | ProgressColumn, enabled: bool = True) -> LoggedProgress:
    """The progress of a long command on stderr (see the module docstring): ``columns`` for the terminal's bar."""
    return LoggedProgress(*columns, enabled=enabled, console=Console(stderr=True), interval_s=log_interval_s())
