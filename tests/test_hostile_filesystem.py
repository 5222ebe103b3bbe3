"""A hostile filesystem gets one-line errors naming the path and the cause, never a traceback, and no partial
output: a full disk during merge, export and import (a small tmpfs), a read-only target, a path that is a file.

The full and read-only cases need a tmpfs mount (root, a kernel that allows it); elsewhere they are skipped,
saying so."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from click.testing import CliRunner

from factory.cli import cli
from factory.core.errors import EXIT_NOT_FOUND, EXIT_REFUSED, EXIT_UNAVAILABLE


def _mount(path: Path, options: str) -> Path:
    path.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({done.stderr.decode().strip() or 'not root'})")
    return path


@pytest.fixture
def small_disk(tmp_path):
    """A 200 KiB tmpfs: too small for the tiny dataset (a few MB)."""
    disk = _mount(tmp_path / "small", "size=200k")
    yield disk
    subprocess.run(["umount", str(disk)], check=False)


@pytest.fixture
def read_only(tmp_path):
    disk = _mount(tmp_path / "ro", "size=1m,ro")
    yield disk
    subprocess.run(["umount", str(disk)], check=False)


def _one_line_error(result, code: int, *needles: str) -> None:
    assert result.exit_code == code, result.output
    assert "Traceback" not in result.output and not isinstance(result.exception, OSError | AssertionError)
    errors = [line for line in result.output.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1, result.output
    for needle in needles:
        assert needle in errors[0], (needle, errors[0])


def test_a_full_disk_during_merge_export_and_import_is_named_and_leaves_nothing(
    tiny_job, tiny_dataset, tmp_path, small_disk
) -> None:
    runner = CliRunner()
    from factory.datasets.gqcnn.export import export_gqcnn

    gq = export_gqcnn(tiny_dataset, tmp_path / "gq", progress=False)
    commands = {
        "merge": ["merge", str(tiny_job), "--dataset", str(small_disk / "ds"), "--no-progress"],
        "export": ["export", str(tiny_dataset), str(small_disk / "x")],
        "import": ["import", str(gq), "--dataset", str(small_disk / "imp"), "--no-progress"],
    }
    for name, args in commands.items():
        result = runner.invoke(cli, args)
        _one_line_error(result, EXIT_UNAVAILABLE, str(small_disk), "No space left on device")
        assert list(small_disk.iterdir()) == [], (name, list(small_disk.iterdir()))  # no partial folder, no lock


def test_a_read_only_target_is_refused_before_anything_is_written(tiny_job, tiny_dataset, read_only) -> None:
    runner = CliRunner()
    for args in (
        ["merge", str(tiny_job), "--dataset", str(read_only / "ds"), "--no-progress"],
        ["export", str(tiny_dataset), str(read_only / "x")],
    ):
        _one_line_error(runner.invoke(cli, args), EXIT_REFUSED, str(read_only), "Read-only file system")


def test_a_path_that_is_a_file_is_named_as_one(tiny_job, tiny_dataset, tmp_path) -> None:
    file = tmp_path / "afile"
    file.write_text("not a folder")
    runner = CliRunner()
    _one_line_error(runner.invoke(cli, ["status", str(file)]), EXIT_NOT_FOUND, f"{file} is a file, not a job's output")
    for args in (
        ["export", str(tiny_dataset), str(file / "x")],
        ["merge", str(tiny_job), "--dataset", str(file / "ds"), "--no-progress"],
    ):
        _one_line_error(runner.invoke(cli, args), EXIT_REFUSED, f"{file} is a file, not a folder")
