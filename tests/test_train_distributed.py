"""Ray Train (DDP) training: two CPU workers on the session's local Ray train a few steps into one run folder, and
their first steps are those one process computes for both ranks' batches."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from factory.core.ray_connect import RayUnavailable, check_reachable
from factory.core.seeding import derive_seed
from factory.datasets.dataset import Dataset
from factory.datasets.reader import GraspDataset, make_grasp_loader
from factory.training import run_files as rf
from factory.training.checkpoint import load_model, read_checkpoint
from factory.training.data import load_split
from factory.training.distributed import RAY_TRAIN, train_distributed
from factory.training.spec import TrainSpec, default_train_spec
from workers.learning.augment import Augmentation
from workers.learning.gqcnn import GQCNN
from workers.learning.schedule import staircase_lr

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
        precision="fp32",
    )
    run = tmp_path / "run"
    result = train_distributed(separable_dataset, run, spec, num_workers=2)
    record = json.loads((run / rf.TRAIN_FILE).read_text())
    rows = rf.read_metrics(run)

    # The first row's train_loss is the mean over both ranks' batches of steps 1 and 2, as one process computes
    # them: the seeded initial model, each rank's share of the epoch, and between the steps one SGD step on the
    # mean of the two ranks' losses (what DDP's averaged gradients are). Rank 0's batches alone give another mean.
    losses = _two_ddp_steps_in_one_process(separable_dataset, spec, record["normalization"], ranks=2)
    assert rows[0]["step"] == 2
    assert rows[0]["train_loss"] == pytest.approx(sum(sum(step) for step in losses) / 4, rel=1e-4)
    rank0_only = (losses[0][0] + losses[1][0]) / 2
    assert abs(rows[0]["train_loss"] - rank0_only) > 1e-3

    assert result.run == run.resolve()
    assert result.steps == 4
    assert result.final["step"] == 4
    assert result.best is not None and result.best["step"] in (2, 4)
    assert result.seconds > 0 and result.images_per_s > 0

    assert record["world_size"] == 2
    assert record["spec"]["num_workers"] == 0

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


def _two_ddp_steps_in_one_process(dataset: Path, spec: TrainSpec, norm: dict, ranks: int) -> list[list[float]]:
    """losses[s][r]: the loss of rank r's batch at step s + 1 (s = 0, 1) of a DDP run of ``ranks`` ranks, computed
    in this process from the spec's seeds (fp32, no noise)."""
    model = GQCNN(spec.model.variant, generator=torch.Generator().manual_seed(derive_seed(spec.seed, "init") % 2**63))
    model.set_normalization(norm["im_mean"], norm["im_std"], norm["pose_mean"], norm["pose_std"])
    opt = spec.optimizer
    optimizer = torch.optim.SGD(
        model.parameters(), lr=opt.base_lr, momentum=opt.momentum, weight_decay=opt.l2_regularizer
    )
    train_rows = load_split(Dataset(dataset), spec.split).train
    augmentation = Augmentation(None, spec.augment.symmetry, derive_seed(spec.seed, "aug"))
    batches = []
    for rank in range(ranks):
        part = GraspDataset(dataset, spec.split, "train", transform=augmentation, rows=train_rows)
        loader = make_grasp_loader(
            part,
            spec.batch_size,
            0,
            derive_seed(spec.seed, "order"),
            num_replicas=ranks,
            rank=rank,
            mix_chunks=spec.mix_chunks,
        )
        loader.set_epoch(0, 0)
        it = iter(loader)
        batches.append([next(it), next(it)])
    losses = []
    model.train()
    for step in range(2):
        per_rank = [F.cross_entropy(model(b[step]["image"], b[step]["pose"]), b[step]["label"]) for b in batches]
        losses.append([float(loss.detach()) for loss in per_rank])
        for group in optimizer.param_groups:
            group["lr"] = staircase_lr(
                step, opt.base_lr, opt.decay_rate, opt.decay_epochs, spec.batch_size, len(train_rows)
            )
        optimizer.zero_grad()
        (torch.stack(per_rank).sum() / ranks).backward()  # DDP averages the ranks' gradients
        optimizer.step()
    return losses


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
