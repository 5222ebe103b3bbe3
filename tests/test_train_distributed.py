"""Ray Train (DDP) training: two CPU workers on the session's local Ray train a few steps into one run folder."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from factory.core.ray_connect import RayUnavailable, check_reachable
from factory.datasets.dataset import Dataset
from factory.training import run_files as rf
from factory.training.checkpoint import load_model, read_checkpoint
from factory.training.distributed import RAY_TRAIN, train_distributed
from factory.training.spec import default_train_spec

ROW_KEYS = {
    "epoch",
    "step",
    "train_loss",
    "val_loss",
    "val_accuracy",
    "val_auc",
    "val_precision",
    "val_recall",
    "val_baseline_accuracy",
}


def test_two_workers_train_into_one_run_folder(ray_session, separable_dataset, tmp_path) -> None:
    # 960 training datapoints: 15 batches of 32 per rank and epoch, so an evaluation every 2 steps (0.1 epoch).
    spec = default_train_spec(
        name="ddp-test",
        max_steps=4,
        batch_size=32,
        eval_batch_size=256,
        eval_every_epochs=0.1,
        num_workers=0,
        model={"variant": "head"},
        augment={"noise": False},
    )
    run = tmp_path / "run"
    result = train_distributed(separable_dataset, run, spec, num_workers=2)

    assert result.run == run.resolve()
    assert result.steps == 4
    assert result.final["step"] == 4
    assert result.best is not None and result.best["step"] in (2, 4)
    assert result.seconds > 0 and result.images_per_s > 0

    record = json.loads((run / rf.TRAIN_FILE).read_text())
    assert record["world_size"] == 2
    assert record["spec"]["num_workers"] == 0

    rows = rf.read_metrics(run)
    assert [r["step"] for r in rows] == [2, 4]
    for row in rows:
        assert ROW_KEYS <= set(row)
        assert row["images_seen"] == row["step"] * 2 * 32  # both ranks' batches
        # Rank 0 evaluates the whole validation part, and the accuracy is its confusion matrix's.
        c = row["val_confusion"]
        assert row["val_count"] == len(Dataset(separable_dataset).split("image_wise")[1]) == sum(c.values())
        assert row["val_accuracy"] == (c["tp"] + c["tn"]) / row["val_count"]

    model, state = load_model(rf.last_checkpoint(run))
    assert state["step"] == 4 and not model.training
    _, best_state = load_model(rf.best_checkpoint(run))
    assert best_state["step"] == result.best["step"]

    # Ray Train's own checkpoints: copies of last.safetensors, the latest at step 4.
    saved = sorted((run / RAY_TRAIN / spec.name).glob(f"*/{rf.LAST}"))
    assert saved, f"no Ray Train checkpoint under {run / RAY_TRAIN}"
    steps = {read_checkpoint(p)[1]["step"] for p in saved}
    assert 4 in steps and steps <= {2, 4}

    # The same folder again without resume is refused before any worker starts.
    with pytest.raises(rf.RunError, match="already holds a training run"):
        train_distributed(separable_dataset, run, spec, num_workers=2)


def test_refusals_come_before_ray(tmp_path: Path, separable_dataset) -> None:
    spec = default_train_spec(max_steps=1)
    with pytest.raises(rf.RunError, match="nothing to resume"):
        train_distributed(separable_dataset, tmp_path / "empty", spec, resume=True)
    with pytest.raises(rf.RunError, match="at least 1"):
        train_distributed(separable_dataset, tmp_path / "run", spec, num_workers=0)


@pytest.mark.parametrize(
    ("address", "message"),
    [("127.0.0.1:1", "nothing answers at 127.0.0.1:1"), ("ray://127.0.0.1:1", "nothing answers"), ("h:x", "not a Ray")],
)
def test_an_unreachable_address_is_refused_at_once(address: str, message: str) -> None:
    # ray.init itself would retry an unreachable host:port for about a quarter of an hour.
    with pytest.raises(RayUnavailable, match=message):
        check_reachable(address)
