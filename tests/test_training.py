"""Training and evaluation end to end on small synthetic datasets: learning, resume, checkpoints, errors, CLI."""

from __future__ import annotations

import json
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from factory.cli import cli
from factory.core.errors import EXIT_BAD_INPUT, EXIT_NOT_FOUND
from factory.core.layout import DATASET_FILE
from factory.core.spec import NoiseSpec, PatchSpec
from factory.core.spec_files import SpecError
from factory.datasets.dataset import Dataset, save_split
from factory.datasets.dataset_builder import seal_dataset
from factory.datasets.reader import ChunkShuffleSampler, GraspDataset, GroupBatchSampler, make_grasp_loader
from factory.training import run_files as rf
from factory.training.checkpoint import CheckpointError, load_model, read_checkpoint
from factory.training.data import TrainingDataError, normalization
from factory.training.loop import train
from factory.training.spec import default_train_spec, load_train_spec
from workers.learning.augment import Augmentation
from workers.learning.precision import native_bf16

REQUIRED = ("epoch", "step", "train_loss", "val_loss", "val_accuracy", "val_auc", "val_precision", "val_recall")


# The paper's network learns in `trained`; the tests of the loop's mechanics (resume, kills, refusals, logs) run
# gqcnn HEAD's, a third of its size, which takes a third of the time per step and goes through the same loop.
PAPER = {"variant": "2017"}


def quick(**overrides):
    """A short CPU run: batches of 64, no loader workers, frequent evaluations, gqcnn HEAD's network."""
    values = {"batch_size": 64, "num_workers": 0, "epochs": 2, "eval_every_epochs": 0.5, "model": {"variant": "head"}}
    return default_train_spec(**{**values, **overrides})


def weights(path: Path) -> dict[str, torch.Tensor]:
    tensors, _ = read_checkpoint(path)
    return tensors


@pytest.fixture(scope="module")
def trained(separable_dataset, tmp_path_factory) -> tuple[Path, object]:
    run = tmp_path_factory.mktemp("train") / "run"
    result = train(separable_dataset, run, quick(model=PAPER), progress=False)
    return run, result


def test_training_beats_the_majority_baseline(trained):
    run, result = trained
    final = result.final
    assert final["val_accuracy"] > final["val_baseline_accuracy"] + 0.1
    assert final["val_auc"] > 0.9
    rows = rf.read_metrics(run)
    assert [r["step"] for r in rows] == [r for r in range(1, result.steps + 1) if r % 8 == 0 or r == result.steps]
    for row in rows:
        assert all(k in row for k in (*REQUIRED, "val_baseline_accuracy"))
    assert result.best["val_accuracy"] == max(r["val_accuracy"] for r in rows)


def test_run_folder_is_complete_and_checkpoints_are_not_pickles(trained, separable_dataset):
    run, result = trained
    for name in ("train.json", "train.yaml", "metrics.jsonl", "README.md"):
        assert (run / name).is_file(), name
    for name in ("loss.png", "accuracy.png", "roc.png", "precision_recall.png"):
        assert (run / "plots" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert any((run / "tensorboard").glob("events.out.tfevents.*"))
    record = json.loads((run / "train.json").read_text())
    assert record["dataset"]["version_id"] == Dataset(separable_dataset).version
    assert record["spec"]["optimizer"]["decay_epochs"] == 0.2 and record["packages"]["torch"]
    assert load_train_spec(run / "train.yaml").model_dump() == quick(model=PAPER).model_dump()
    card = (run / "README.md").read_text()
    assert Dataset(separable_dataset).version in card and "factory train" in card
    last = (run / "checkpoints" / "last.safetensors").read_bytes()
    header = json.loads(last[8 : 8 + int.from_bytes(last[:8], "little")])
    assert header["__metadata__"]["format"].startswith("grasp-factory-gqcnn")
    assert any(k.startswith("optim.") for k in header)  # momentum buffers travel with last
    model, state = load_model(run / "checkpoints" / "best.safetensors")
    assert state["step"] == result.best["step"] and float(model.im_std) > 0
    bad = run.parent / "pickled.safetensors"
    bad.write_bytes(pickle.dumps({"model.fc5.bias": torch.zeros(2)}))
    with pytest.raises(CheckpointError, match="not a readable safetensors"):
        load_model(bad)


def test_normalisation_statistics_match_numpy(separable_dataset):
    ds = Dataset(separable_dataset)
    train_idx, _ = ds.split("image_wise")
    images = ds.read("depth_ims_tf_table")[train_idx].astype(np.float64)
    poses = ds.read("hand_poses")[train_idx][:, 2].astype(np.float64)
    norm = normalization(ds, train_idx)
    assert norm["im_mean"] == pytest.approx(images.mean(), rel=1e-12)
    assert norm["im_std"] == pytest.approx(images.std(), rel=1e-9)
    assert norm["pose_mean"][0] == pytest.approx(poses.mean(), rel=1e-12)
    assert norm["pose_std"][0] == pytest.approx(poses.std(), rel=1e-9)


def test_resumed_run_ends_with_the_same_weights(separable_dataset, tmp_path):
    # 7 steps of 64 over 960 training rows: the interruption at step 3 falls mid-epoch (15 batches an epoch).
    spec = quick(max_steps=7, eval_every_epochs=1.0)
    whole = train(separable_dataset, tmp_path / "whole", spec, progress=False)
    assert whole.steps == 7
    train(separable_dataset, tmp_path / "parts", quick(max_steps=3, eval_every_epochs=1.0), progress=False)
    # The rest with two spawned loader workers: the batches (and their noise) do not depend on them.
    resumed = train(
        separable_dataset,
        tmp_path / "parts",
        quick(max_steps=7, eval_every_epochs=1.0, num_workers=2),
        resume=True,
        progress=False,
    )
    assert resumed.steps == 7
    a = weights(tmp_path / "whole" / "checkpoints" / "last.safetensors")
    b = weights(tmp_path / "parts" / "checkpoints" / "last.safetensors")
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_evaluation_checkpoints_are_kept_and_can_be_evaluated(separable_dataset, tmp_path):
    from factory.training.evaluate import load_run_checkpoint

    # 15 batches an epoch, an evaluation every 0.2 epoch: at steps 3 and 6, the last also the final one.
    run = tmp_path / "run"
    train(separable_dataset, run, quick(max_steps=6, eval_every_epochs=0.2, keep_evaluation_checkpoints=True))
    rows = rf.read_metrics(run)
    assert [r["step"] for r in rows] == [3, 6]
    kept = sorted(p.name for p in (run / rf.CHECKPOINTS).glob("step-*.safetensors"))
    assert kept == ["step-3.safetensors", "step-6.safetensors"]
    # The weights at the last evaluation are the last checkpoint's; those at step 3 are other weights.
    last, at6, at3 = (weights(run / rf.CHECKPOINTS / n) for n in ("last.safetensors", *reversed(kept)))
    model_keys = [k for k in at6 if k in last]
    assert model_keys and all(torch.equal(last[k], at6[k]) for k in model_keys)
    assert not all(torch.equal(at3[k], at6[k]) for k in model_keys)
    _, path, _, state, _ = load_run_checkpoint(run, "step-3", "cpu")
    assert path.name == "step-3.safetensors" and state["step"] == 3
    with pytest.raises(rf.RunError, match=r"no checkpoints/step-4\.safetensors .*it has: best, last, step-3, step-6"):
        load_run_checkpoint(run, "step-4", "cpu")
    with pytest.raises(rf.RunError, match="checkpoint must be best, last or step-N, not 'step-03'"):
        load_run_checkpoint(run, "step-03", "cpu")
    # The CLI takes the same names.
    done = CliRunner().invoke(
        cli, ["evaluate", str(run), str(separable_dataset), "--checkpoint", "step-3", "--no-record"]
    )
    assert done.exit_code == 0, done.output
    # Off by default: no evaluation's weights are kept.
    train(separable_dataset, tmp_path / "plain", quick(max_steps=3, eval_every_epochs=0.2))
    assert not list((tmp_path / "plain" / rf.CHECKPOINTS).glob("step-*"))


def test_a_kill_in_the_final_evaluation_keeps_the_steps_and_resume_evaluates(separable_dataset, tmp_path, monkeypatch):
    import factory.training.loop as loop

    spec = quick(max_steps=3, eval_every_epochs=100.0)  # one evaluation: the final one
    real = loop.evaluate_model

    def killed(*args, **kwargs):
        raise KeyboardInterrupt

    run = tmp_path / "run"
    monkeypatch.setattr(loop, "evaluate_model", killed)
    with pytest.raises(KeyboardInterrupt):
        train(separable_dataset, run, spec, progress=False)
    last = run / "checkpoints" / "last.safetensors"
    _, saved = read_checkpoint(last)
    assert saved["step"] == 3 and saved[loop.FINAL_PENDING] and not (run / "checkpoints" / "best.safetensors").exists()
    monkeypatch.setattr(loop, "evaluate_model", real)
    resumed = train(separable_dataset, run, spec, resume=True, progress=False)
    assert resumed.steps == 3 and resumed.final["step"] == 3 and resumed.best["step"] == 3
    _, saved = read_checkpoint(last)
    assert loop.FINAL_PENDING not in saved and (run / "checkpoints" / "best.safetensors").is_file()
    whole = train(separable_dataset, tmp_path / "whole", spec, progress=False)
    assert whole.final == resumed.final  # the same weights, evaluated alike
    a, b = weights(last), weights(tmp_path / "whole" / "checkpoints" / "last.safetensors")
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_resume_refuses_another_spec_or_dataset(separable_dataset, tmp_path):
    run = tmp_path / "run"
    train(separable_dataset, run, quick(max_steps=1), progress=False)
    with pytest.raises(rf.RunError, match=r"optimizer.base_lr: 0.01 → 0.02"):
        train(separable_dataset, run, quick(max_steps=2, optimizer={"base_lr": 0.02}), resume=True, progress=False)
    with pytest.raises(rf.RunError, match="already holds a training run"):
        train(separable_dataset, run, quick(max_steps=2), progress=False)
    record = json.loads((run / "train.json").read_text())
    edited = {**record, "normalization": {**record["normalization"], "im_mean": 0.5}}
    (run / "train.json").write_text(json.dumps(edited))
    with pytest.raises(rf.RunError, match=r"not this run's checkpoint: normalisation"):
        train(separable_dataset, run, quick(max_steps=2), resume=True, progress=False)
    (run / "train.json").write_text(json.dumps(record))
    other = tmp_path / "other"
    shutil.copytree(separable_dataset, other)
    meta = json.loads((other / DATASET_FILE).read_text())
    meta["version_id"] = "edited"
    (other / DATASET_FILE).write_text(json.dumps(meta))
    with pytest.raises(rf.RunError, match="edited"):
        train(other, run, quick(max_steps=2), resume=True, progress=False)
    # A run recorded before mix_chunks existed batched one chunk at a time: resuming it needs mix_chunks 1, and
    # the record then says so.
    record = json.loads((run / "train.json").read_text())
    del record["spec"]["mix_chunks"]
    (run / "train.json").write_text(json.dumps(record))
    with pytest.raises(rf.RunError, match=r"mix_chunks: 1 → 512"):
        train(separable_dataset, run, quick(max_steps=2), resume=True, progress=False)
    assert train(separable_dataset, run, quick(max_steps=2, mix_chunks=1), resume=True, progress=False).steps == 2
    assert json.loads((run / "train.json").read_text())["spec"]["mix_chunks"] == 1


def test_empty_or_single_class_splits_are_refused(separable_dataset, tmp_path):
    ds_dir = tmp_path / "ds"
    shutil.copytree(separable_dataset, ds_dir)
    ds = Dataset(ds_dir)
    train_idx, val_idx = ds.split("image_wise")
    negatives = train_idx[ds.read("robust_ferrari_canny")[train_idx] == 0]
    # Splits made so (and recorded: an unrecorded edit is refused as damage before these checks).
    save_split(ds_dir, "image_wise", negatives, np.concatenate([val_idx, np.setdiff1d(train_idx, negatives)]))
    seal_dataset(ds_dir, ds.meta)
    with pytest.raises(TrainingDataError, match="single-class"):
        train(ds_dir, tmp_path / "r1", quick(), progress=False)
    save_split(ds_dir, "object_wise", np.arange(ds.num_datapoints), np.zeros(0, np.int64))
    seal_dataset(ds_dir, ds.meta)
    with pytest.raises(TrainingDataError, match="no validation datapoints"):
        train(ds_dir, tmp_path / "r2", quick(split="object_wise"), progress=False)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("kind: train\nbatch_size: 0\n", "batch_size: Input should be greater than or equal to 1"),
        ("kind: train\noptimizer: {momentum: 1.5}\n", "optimizer.momentum"),
        ("kind: train\nsplit: random\n", "split"),
        ("kind: train\nlearning_rate: 0.1\n", "learning_rate: unknown key"),
        ("name: not-a-train-spec\n", "kind: must be 'train'"),
        ("kind: train\naugment: {noise: false, noise_model: {gp_rate: 0.1}}\n", "noise_model is set"),
        ("kind: train\nepochs: '5'\n", "epochs: Input should be a valid integer"),
        ("kind: train\nepochs: 5.0\n", "epochs: Input should be a valid integer"),
        ("kind: train\nseed: true\n", "seed: Input should be a valid integer"),
        ("kind: train\naugment: {noise: 1}\n", "augment.noise: Input should be a valid boolean"),
        ("kind: train\noptimizer: {base_lr: '0.1'}\n", "optimizer.base_lr: Input should be a valid number"),
    ],
)
def test_bad_training_specs_name_the_field(tmp_path, text, message):
    path = tmp_path / "train.yaml"
    path.write_text(text)
    with pytest.raises(SpecError, match="invalid training spec") as info:
        load_train_spec(path)
    assert message in str(info.value)


def test_train_batches_do_not_depend_on_workers_and_resume_mid_epoch(separable_dataset):
    data = GraspDataset(separable_dataset, "image_wise", "train")
    sampler = GroupBatchSampler(ChunkShuffleSampler(data, seed=9), batch_size=64, group=4)
    sampler.set_epoch(2)
    whole = [r for group in sampler for r in group]
    assert [r.key for r in whole] == [(2, 0, k) for k in range(15)]
    assert np.array_equal(np.sort(np.concatenate([r.items for r in whole])), np.arange(len(data)))
    sampler.set_epoch(2, start=6)
    tail = [r for group in sampler for r in group]
    assert [r.key for r in tail] == [r.key for r in whole[6:]]
    assert all(np.array_equal(a.items, b.items) for a, b in zip(tail, whole[6:], strict=True))
    # Through the training loader, noise and symmetries included: the same bytes in the main process (0 workers)
    # and from two spawned loader workers, resumed at the same batch.
    augmented = GraspDataset(separable_dataset, "image_wise", "train", transform=Augmentation(NoiseSpec(), "d4", 9))
    runs = []
    for workers in (0, 2):
        loader = make_grasp_loader(augmented, 64, workers, seed=9, group=4)
        loader.set_epoch(2, 6)
        runs.append(list(loader))
    assert len(runs[0]) == len(runs[1]) == len(tail)
    for main, spawned, request in zip(*runs, tail, strict=True):
        np.testing.assert_array_equal(main["index"].numpy(), data.indices[request.items])
        assert main.keys() == spawned.keys() and all(torch.equal(main[k], spawned[k]) for k in main)
    plain = data.batch(tail[0].items)["image"]
    assert not torch.equal(runs[0][0]["image"], plain)  # the transform did change the images


def test_cli_train_and_evaluate(trained, separable_dataset, tmp_path):
    runner = CliRunner()
    run = tmp_path / "cli-run"
    result = runner.invoke(
        cli,
        [
            "train",
            str(separable_dataset),
            "--out",
            str(run),
            "--config",
            "gqcnn-quick",
            "--max-steps",
            "2",
            "--set",
            "model.variant=head",
            "--no-progress",
        ],
    )
    assert result.exit_code == 0, result.output
    assert "val accuracy" in result.output and (run / "checkpoints" / "best.safetensors").is_file()
    result = runner.invoke(
        cli, ["evaluate", str(trained[0]), str(separable_dataset), "--split", "object_wise", "--json"]
    )
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)  # the progress bar goes to stderr
    assert report["split"] == "object_wise" and report["same_dataset"]
    m = report["metrics"]
    assert m["count"] == len(Dataset(separable_dataset).split("object_wise")[1])
    assert set(m) >= {"accuracy", "auc", "precision", "recall", "baseline_accuracy", "confusion"}
    assert set(report["per_family"]) == {"pit", "bump"}
    assert sum(f["count"] for f in report["per_family"].values()) == m["count"]
    assert report["precision"] == "fp32"  # the run's own
    args = ["evaluate", str(trained[0]), str(separable_dataset), "--split", "object_wise", "--no-progress", "--json"]
    # auto: bf16 only on a CPU that computes it natively (emulated, this evaluation would take minutes).
    result = runner.invoke(cli, [*args, "--precision", "auto"])
    assert result.exit_code == 0, result.output
    auto = json.loads(result.stdout)
    assert auto["precision"] == ("bf16" if native_bf16() else "fp32") and auto["metrics"]["count"] == m["count"]
    assert abs(auto["metrics"]["auc"] - m["auc"]) < 0.02
    text = runner.invoke(cli, ["evaluate", str(trained[0]), str(separable_dataset), "--part", "all"])
    assert text.exit_code == 0 and "ROC AUC" in text.output and "1,200 datapoints" in text.output
    bad = runner.invoke(cli, ["train", str(separable_dataset), "--out", str(run), "--epochs", "0"])
    assert bad.exit_code == EXIT_BAD_INPUT and "epochs" in bad.output
    missing = runner.invoke(cli, ["evaluate", str(tmp_path / "nowhere"), str(separable_dataset)])
    assert missing.exit_code == EXIT_NOT_FOUND and "train.json" in missing.output


def test_evaluations_show_progress_in_a_log(separable_dataset, tmp_path, monkeypatch, capsys):
    import factory.training.loop as loop

    monkeypatch.setattr(loop, "LOG_EVERY_S", 1e-9)  # a line at every batch
    train(separable_dataset, tmp_path / "run", quick(max_steps=2, eval_batch_size=64), progress=True)
    err = capsys.readouterr().err
    assert "step 1/2" in err and "step 2/2" in err
    val = len(Dataset(separable_dataset).split("image_wise")[1])
    assert f"evaluate step 2: {val:,}/{val:,} validation datapoints" in err


def test_trains_on_an_imported_gqcnn_folder_and_evaluates_across_datasets(tiny_dataset, tmp_path):
    from factory.datasets.gqcnn.export import export_gqcnn
    from factory.datasets.gqcnn.importer import import_gqcnn
    from factory.training.evaluate import evaluate_run

    export = tmp_path / "export"
    export_gqcnn(tiny_dataset, export, datapoints_per_file=100, progress=False)
    imported = tmp_path / "imported"
    import_gqcnn(export, imported, progress=False)
    result = train(imported, tmp_path / "run", quick(max_steps=2, split="object_wise"), progress=False)
    record = json.loads((tmp_path / "run" / "train.json").read_text())
    assert result.steps == 2 and record["dataset"]["version_id"] == Dataset(imported).version
    assert record["noise"]["gamma_shape"] == 1000.0  # an import carries no job config: Dex-Net's noise model
    # A run trained on one dataset (the import), evaluated on another (all of it).
    other = evaluate_run(tmp_path / "run", tiny_dataset, split="object_wise", part="all")
    assert not other["same_dataset"] and other["metrics"]["count"] == Dataset(tiny_dataset).num_datapoints
    assert other["per_family"] and set(other["per_family"]) <= {"can", "bottle", "mug"}


def test_precision_is_fp32_unless_bf16_or_auto_is_asked_for(tmp_path):
    assert default_train_spec().precision == "fp32"
    assert default_train_spec(precision="bf16").precision == "bf16"
    assert default_train_spec(precision="auto").precision == "auto"
    path = tmp_path / "train.yaml"
    path.write_text("kind: train\nprecision: fp16\n")
    with pytest.raises(SpecError, match="precision: Input should be 'auto', 'fp32' or 'bf16'"):
        load_train_spec(path)


@pytest.mark.parametrize("native", [True, False])
def test_auto_precision_is_bf16_only_where_the_hardware_has_it(monkeypatch, native):
    import warnings

    import workers.learning.precision as precision

    monkeypatch.setattr(precision, "native_bf16", lambda: native)
    cpu, gpu = torch.device("cpu"), torch.device("cuda")
    assert precision.resolve_precision("auto", cpu) == ("bf16" if native else "fp32")
    assert precision.resolve_precision("auto", gpu) == "bf16" and precision.resolve_precision("fp32", cpu) == "fp32"
    assert precision.use_bf16(None, cpu) is native and precision.use_bf16(False, gpu) is False
    precision._warn_emulated_bf16.cache_clear()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for _ in range(3):  # an explicit bf16 is kept; without native bf16 it warns once per process
            assert precision.resolve_precision("bf16", cpu) == "bf16"
    emulated = [w for w in caught if "no native bf16" in str(w.message)]
    assert len(emulated) == (0 if native else 1)
    with pytest.raises(ValueError, match="precision must be one of auto, fp32, bf16"):
        precision.resolve_precision("fp16", cpu)


def test_auto_precision_follows_what_torch_reports_of_the_cpu(monkeypatch):
    import workers.learning.precision as precision

    for caps, native in (({"amx_bf16": True}, True), ({"avx512_bf16": True}, True), ({"avx2": True}, False)):
        monkeypatch.setattr(torch.cpu, "get_capabilities", lambda caps=caps: caps)
        precision.native_bf16.cache_clear()
        assert precision.native_bf16() is native, caps
    monkeypatch.undo()
    precision.native_bf16.cache_clear()


def test_an_auto_run_records_what_it_resolved_to(separable_dataset, tmp_path):
    train(separable_dataset, tmp_path / "run", quick(max_steps=1, precision="auto"), progress=False)
    record = json.loads((tmp_path / "run" / "train.json").read_text())
    assert record["spec"]["precision"] == "auto" and record["precision"] == ("bf16" if native_bf16() else "fp32")
    # Its config has no patch or gripper section: the run keeps the defaults for planning, and says so.
    assert record["planning"]["patch"] == PatchSpec().model_dump(mode="json")
    assert record["planning"]["source"] == "the defaults: no job recorded them"


@pytest.mark.skipif(
    not native_bf16(),
    reason="this CPU has no native bf16 (AMX or AVX512_BF16): torch emulates it, ~20x slower than float32 "
    "(an hour for this test on a 2-core AVX2 machine)",
)
def test_bf16_training_learns_repeats_and_stores_float32(separable_dataset, tmp_path):
    spec = quick(precision="bf16")
    first = train(separable_dataset, tmp_path / "a", spec, progress=False)
    train(separable_dataset, tmp_path / "b", spec, progress=False)
    assert first.final["val_auc"] > 0.9 and first.final["val_accuracy"] > first.final["val_baseline_accuracy"] + 0.1
    a = weights(tmp_path / "a" / "checkpoints" / "last.safetensors")
    b = weights(tmp_path / "b" / "checkpoints" / "last.safetensors")
    # Same thread count (this process's), same spec: the same weights, bit for bit; stored as float32.
    for k in a:
        assert a[k].dtype == torch.float32 and torch.equal(a[k], b[k]), k
    model, _ = load_model(tmp_path / "a" / "checkpoints" / "best.safetensors", torch.device("cpu"))
    assert model.fc3.weight.dtype == torch.float32


def test_sigterm_stops_training_cleanly(separable_dataset, tmp_path):
    """SIGTERM (``ray job stop``, a pod's deletion) mid-training: exit 143 with the resume command, the run's lock
    released, no loader worker left behind, no leaked-semaphore warning."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from conftest import kill_marked, marked_pids

    spec = tmp_path / "long.yaml"
    spec.write_text(
        "kind: train\nname: long\nepochs: 200\nbatch_size: 64\nnum_workers: 2\neval_every_epochs: 50\n"
        "model: {variant: head}\n"
    )
    run = tmp_path / "run"
    mark = f"factory-train-{os.getpid()}-{time.monotonic_ns()}"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "factory",
            "train",
            str(separable_dataset),
            "--out",
            str(run),
            "--config",
            str(spec),
            "--no-progress",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "FACTORY_TEST_MARK": mark},
    )
    try:
        deadline = time.monotonic() + 120
        # Loader workers up (the command and its two workers): training is under way.
        while time.monotonic() < deadline and len(marked_pids(mark)) < 3 and proc.poll() is None:
            time.sleep(0.05)
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
        time.sleep(1.0)
        left = marked_pids(mark)
    finally:
        kill_marked(mark)
    assert proc.returncode == 143, err[-2000:]
    assert "interrupted (SIGTERM); continue with: factory train" in err and "Traceback" not in err, err[-2000:]
    assert "leaked semaphore" not in err, err[-2000:]
    assert left == [], f"processes left behind: {left}"
    assert not (run / ".lock.json").exists()
    record = rf.read_record(run)
    assert record["spec"]["name"] == "long"


def test_a_run_records_the_noise_its_training_images_carried(trained):
    """Added in training (the dataset's job model, or an override), at generation (whatever training was asked),
    or none: what a benchmark must render its scenes with to show the network images like its training images."""
    from types import SimpleNamespace

    from factory.training.data import images_noise, training_noise

    def dataset(noise: dict | None):
        return SimpleNamespace(uri="stand-in", meta={"config": {} if noise is None else {"noise": noise}})

    dexnet = NoiseSpec().model_dump(mode="json")
    plain = dataset(None)  # no job noise section: Dex-Net's model, added in training
    assert images_noise(plain, training_noise(plain, True, None)) == {"model": dexnet, "added": "training"}
    assert images_noise(plain, training_noise(plain, False, None)) == {"model": None, "added": None}
    override = NoiseSpec(gamma_shape=100.0)
    assert images_noise(plain, training_noise(plain, True, override))["model"]["gamma_shape"] == 100.0
    noisy = dataset({**dexnet, "at_generation": True})
    for asked in (True, False):  # training adds nothing to images already made noisy, and cannot make them clean
        assert training_noise(noisy, asked, None) is None
        recorded = images_noise(noisy, training_noise(noisy, asked, None))
        assert recorded == {"model": {**dexnet, "at_generation": True}, "added": "generation"}
    run, _ = trained
    assert rf.read_record(run)["images_noise"] == {"model": dexnet, "added": "training"}
