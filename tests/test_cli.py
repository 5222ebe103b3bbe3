"""The `factory` command: entry points and commands that are not implemented yet."""

from __future__ import annotations

import subprocess
import sys

import pytest
from click.testing import CliRunner

from factory.cli import _PENDING, cli


@pytest.mark.parametrize("command", sorted(_PENDING))
def test_pending_commands_exit_2(command: str) -> None:
    result = CliRunner().invoke(cli, [command, "some-arg", "--flag"])
    assert result.exit_code == 2
    assert "not implemented yet" in result.output


def test_python_dash_m_factory_matches_console_script() -> None:
    out = subprocess.run([sys.executable, "-m", "factory", "--version"], capture_output=True, text=True, check=True)
    assert out.stdout.startswith("factory, version ")


def test_run_defaults_to_the_builtin_smoke_job_and_prints_a_summary(ray_session, tmp_path) -> None:
    out = tmp_path / "o"
    result = CliRunner().invoke(cli, ["run", "--out", str(out), "--no-progress"])
    assert result.exit_code == 0, result.output
    assert "job        smoke" in result.output
    assert "objects    4 analysed, 0 quarantined, 0 failed" in result.output
    assert (out / "ledger.json").exists()
    status = CliRunner().invoke(cli, ["status", str(out)])
    assert status.exit_code == 0 and "finished" in status.output


def test_resume_and_status_refuse_a_folder_that_is_not_a_job(tmp_path) -> None:
    for command in ("resume", "status"):
        result = CliRunner().invoke(cli, [command, str(tmp_path)])
        assert result.exit_code == 1
        assert str(tmp_path) in result.output


def test_jobs_lists_presets() -> None:
    result = CliRunner().invoke(cli, ["jobs"])
    assert result.output.split() == ["dexnet2", "dexnet2-small", "smoke"]
