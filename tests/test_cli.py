"""The `factory` command: entry points, run/status/resume and merge with training."""

from __future__ import annotations

import subprocess
import sys

from click.testing import CliRunner

from factory.cli import cli
from factory.core.errors import EXIT_BAD_INPUT, EXIT_NOT_FOUND


def test_merge_then_train(tiny_job, tmp_path) -> None:
    spec = tmp_path / "t.yaml"
    spec.write_text("kind: train\nname: tiny\nmax_steps: 2\nbatch_size: 32\nnum_workers: 0\nmodel: {variant: head}\n")
    dataset = tmp_path / "ds"
    result = CliRunner().invoke(
        cli, ["merge", str(tiny_job), "--dataset", str(dataset), "--train", str(spec), "--no-progress"]
    )
    assert result.exit_code == 0, result.output
    run = tmp_path / "ds-tiny"
    assert "training   tiny" in result.output and (run / "checkpoints" / "last.safetensors").is_file()
    assert '"step": 2' in (run / "metrics.jsonl").read_text()


def test_a_bad_training_spec_fails_before_merging_or_running(tiny_job, tmp_path) -> None:
    spec = tmp_path / "bad.yaml"
    spec.write_text("kind: train\nbatch_size: -1\n")
    dataset = tmp_path / "ds"
    merged = CliRunner().invoke(cli, ["merge", str(tiny_job), "--dataset", str(dataset), "--train", str(spec)])
    assert merged.exit_code == EXIT_BAD_INPUT and "batch_size" in merged.output and not dataset.exists()
    run = CliRunner().invoke(
        cli, ["run", "--out", str(tmp_path / "o"), "--dataset", str(dataset), "--train", str(spec)]
    )
    assert run.exit_code == EXIT_BAD_INPUT and "batch_size" in run.output and not (tmp_path / "o").exists()
    no_dataset = CliRunner().invoke(cli, ["run", "--out", str(tmp_path / "o"), "--train", "gqcnn-2017"])
    assert no_dataset.exit_code == 2 and "--train needs --dataset" in no_dataset.output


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
        assert result.exit_code == EXIT_NOT_FOUND
        assert str(tmp_path) in result.output


def test_jobs_lists_presets() -> None:
    result = CliRunner().invoke(cli, ["jobs"])
    assert result.output.splitlines() == [
        "benchmark-heldout",
        "benchmark-heldout-families",
        "dexnet2",
        "dexnet2-small",
        "smoke",
        "gqcnn-2017 (training)",
        "gqcnn-heldout (training)",
        "gqcnn-quick (training)",
    ]


def test_json_summaries_are_alone_on_stdout(tiny_job, tmp_path) -> None:
    import json

    def invoke(*args: str) -> dict:
        result = CliRunner().invoke(cli, [*args, "--json", "--no-progress"])
        assert result.exit_code == 0, result.output
        return json.loads(result.stdout)  # nothing else on stdout: the text went to stderr

    dataset = tmp_path / "ds"
    merged = invoke("merge", str(tiny_job), "--dataset", str(dataset))
    meta = json.loads((dataset / "dataset.json").read_text())
    assert (merged["version_id"], merged["datapoints"]) == (meta["version_id"], meta["num_datapoints"])
    assert merged["missing"] == [] and merged["shards"] == len(meta["shards"])
    audited = invoke("audit", str(dataset))
    assert audited["ok"] and "checksums" in audited["checks"] and not any(audited["checks"].values())
    exported = invoke("export", str(dataset), str(tmp_path / "gq"))
    assert exported["datapoints"] == meta["num_datapoints"] and exported["version_id"] == meta["version_id"]
    imported = invoke("import", str(tmp_path / "gq"), "--dataset", str(tmp_path / "back"))
    assert imported["datapoints"] == meta["num_datapoints"] and imported["absent"] == []
    import shutil

    job = shutil.copytree(tiny_job, tmp_path / "job")  # resume rewrites the ledger: not the shared fixture's
    resumed = invoke("resume", str(job))
    assert resumed["ok"] and resumed["shards_run"] == 0 and resumed["shards_reused"] == merged["shards"]
    assert resumed["datapoints_run"] == 0  # everything kept: nothing made now
    status = CliRunner().invoke(cli, ["status", str(job)])
    assert f"datapoints {meta['num_datapoints']:,} (" in status.output
    assert "the latest run made 0, 0/s" in status.output, status.output


def test_every_device_option_defaults_to_auto() -> None:
    """One default across commands: a GPU when torch sees one (gqcnn's and Lightning's users expect it)."""
    commands = {"run", "train", "evaluate", "plan", "benchmark"}
    for name in commands:
        (device,) = [p for p in cli.commands[name].params if p.name == "device"]
        assert device.default == "auto", name
        assert list(device.type.choices) == ["auto", "cpu", "cuda"], name


def test_bash_completion_completes_commands_and_built_in_spec_names() -> None:
    """The script `factory completion bash` prints, run by a real bash: commands, job and training spec names."""
    import os
    import shutil
    from pathlib import Path

    factory = shutil.which("factory", path=str(Path(sys.executable).parent))
    assert factory is not None
    script = (
        'eval "$(factory completion bash)"; '
        'ask() { COMP_WORDS=($1); COMP_CWORD=$2; _factory_completion factory 2>/dev/null; echo "${COMPREPLY[*]}"; }; '
        'ask "factory comp" 1; ask "factory run dexnet" 2; ask "factory train d --config gqcnn-h" 4'
    )
    env = {**os.environ, "PATH": f"{Path(factory).parent}{os.pathsep}{os.environ['PATH']}"}
    out = subprocess.run(["bash", "-c", script], env=env, capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.splitlines() == ["completion", "dexnet2 dexnet2-small", "gqcnn-heldout"]
