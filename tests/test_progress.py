"""Progress in a log: where stderr is not a terminal (a log file, `ray job logs`, `kubectl logs -f`), every long
command prints a plain line per task when it starts, at a steady interval and when it ends."""

from __future__ import annotations

import io
import os
import subprocess
import sys
import time

from rich.console import Console
from rich.progress import BarColumn, TextColumn

from factory.core.progress import LOG_INTERVAL_ENV, LoggedProgress


def _progress(stream: io.StringIO, terminal: bool, enabled: bool = True) -> LoggedProgress:
    console = Console(file=stream, force_terminal=terminal, width=200)
    return LoggedProgress(
        TextColumn("{task.description}"), BarColumn(), enabled=enabled, console=console, interval_s=0.2
    )


def test_a_log_gets_a_line_at_the_start_every_interval_and_at_the_end() -> None:
    stream = io.StringIO()
    with _progress(stream, terminal=False) as bar:
        task = bar.add_task("[bold]merge[/bold]", total=40, detail="shards verified")
        for _ in range(4):
            time.sleep(0.15)
            bar.advance(task, 10)
    lines = stream.getvalue().splitlines()
    assert lines[0].startswith("merge 0/40 (0%)") and lines[0].endswith("shards verified")
    assert lines[-1].startswith("merge 40/40 (100%)")
    assert len(lines) >= 4, lines  # start, at least two intervals in 0.6 s, end
    assert all("━" not in line for line in lines)  # no bar drawn in a log


def test_a_terminal_gets_the_bar_and_no_progress_gets_nothing() -> None:
    terminal = io.StringIO()
    with _progress(terminal, terminal=True) as bar:
        bar.add_task("merge", total=2, completed=1)
    assert "merge" in terminal.getvalue() and "━" in terminal.getvalue()  # the bar, not log lines
    silent = io.StringIO()
    with _progress(silent, terminal=False, enabled=False) as bar:
        bar.add_task("merge", total=2)
        time.sleep(0.3)
    assert silent.getvalue() == ""


def test_merge_logs_its_progress_when_stderr_is_a_file(tiny_job, tmp_path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "factory", "merge", str(tiny_job), "--dataset", str(tmp_path / "ds")],
        capture_output=True,
        text=True,
        env={**os.environ, LOG_INTERVAL_ENV: "0.5"},
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    shards = len(list((tiny_job / "manifests").glob("*.json")))
    assert f"{shards}/{shards} (100%)" in done.stderr, done.stderr
