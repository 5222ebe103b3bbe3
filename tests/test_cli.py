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


def test_run_defaults_to_builtin_smoke_and_reports_missing_stages(tmp_path) -> None:
    result = CliRunner().invoke(cli, ["run", "--out", str(tmp_path / "o")])
    assert result.exit_code == 0, result.output
    assert "job        smoke" in result.output
    assert "NOT IMPLEMENTED" in result.output


def test_jobs_lists_presets() -> None:
    result = CliRunner().invoke(cli, ["jobs"])
    assert result.output.split() == ["dexnet2", "dexnet2-small", "smoke"]
