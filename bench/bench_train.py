"""GQ-CNN training throughput: the model alone, the loader alone, and the two together.

* ``model``: forward + backward + SGD step of the 2017 GQ-CNN (18.0 M parameters) on random tensors already in
  memory, batch 128, in float32 and in bf16 (autocast, channels-last, as the training loop) side by side, each line
  saying whether the CPU computes bf16 natively (where it does not, bf16 runs a tenth of the steps: it is emulated,
  tens of times slower): the ceiling the loader must keep up with; on a CPU beside it the float32 ceiling, the
  step's multiply-adds (3 × the forward's) at the rate this CPU runs conv1_2, and the measured rate's fraction of
  it. ``--model-only`` stops after it.
* ``loader``: the training loader (:func:`factory.datasets.reader.make_grasp_loader`, training's shuffle window)
  over a synthetic 50,000-datapoint merged dataset (bench_reader's), with the training augmentation (Gamma +
  correlated noise, the default symmetries), no model; 0 and 2 spawned workers.
* ``train``: :func:`factory.training.loop.train` for ``--steps`` steps on that dataset (0 and 2 loader workers;
  the evaluation and checkpoint writes at the end are excluded from the rate) in ``--precision`` (default auto:
  bf16 where the CPU has native bf16, else float32), and its ratio to ``model`` in that precision (the target:
  ≥ 0.8, the loader never the bottleneck).

``--learn DATASET --run RUN`` instead reports what a finished (or resumable) training run learned: validation
accuracy, AUC and the majority baseline of RUN's split (train one run per split for object-wise figures), read
from ``factory evaluate``; beside them a logistic regression on the same split (pixels' depth minus the
gripper depth, 30,000 training samples), the floor a GQ-CNN should clear. Usage::

    .venv/bin/python bench/bench_train.py [--steps 40] [--device cpu|cuda] [--precision auto|fp32|bf16] [--model-only]
    .venv/bin/python bench/bench_train.py --learn DATASET --run RUN
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from common import conv_flops_per_s, emit, gqcnn_macs

from workers.learning.precision import PRECISIONS, native_bf16, resolve_precision

BATCH = 128


def model_rate(device: str, steps: int, precision: str) -> float:
    import torch

    from factory.training.inference import autocast_for, channels_last_for
    from workers.learning.gqcnn import GQCNN

    dev = torch.device(device)
    model = GQCNN().to(dev)
    image = torch.rand(BATCH, 1, 32, 32, device=dev) * 0.1 + 0.65
    if channels_last_for(dev, precision):
        # Module.to takes memory_format at run time; torch's overloads of it leave the keyword out.
        model = model.to(memory_format=torch.channels_last)  # type: ignore[call-overload]
        image = image.contiguous(memory_format=torch.channels_last)
    opt = torch.optim.SGD(model.parameters(), lr=0.001, momentum=0.9)
    pose = torch.rand(BATCH, 1, device=dev) * 0.1 + 0.65
    label = torch.randint(0, 2, (BATCH,), device=dev)

    def step() -> None:
        with autocast_for(dev, precision):
            logits = model(image, pose)
        loss = torch.nn.functional.cross_entropy(logits.float(), label)
        opt.zero_grad()
        loss.backward()
        opt.step()

    for _ in range(3):
        step()
    if dev.type == "cuda":
        torch.cuda.synchronize()
    start = time.perf_counter()
    for _ in range(steps):
        step()
    if dev.type == "cuda":
        torch.cuda.synchronize()
    return steps * BATCH / (time.perf_counter() - start)


def loader_rate(root: Path, workers: int) -> float:
    from factory.core.spec import NoiseSpec
    from factory.datasets.dataset import MIX_CHUNKS
    from factory.datasets.reader import GraspDataset, make_grasp_loader
    from factory.training.spec import AugmentSpec
    from workers.learning.augment import Augmentation

    augment = AugmentSpec()
    data = GraspDataset(root, "image_wise", "train", transform=Augmentation(NoiseSpec(), augment.symmetry, 1))
    loader = make_grasp_loader(data, BATCH, workers, seed=1, mix_chunks=MIX_CHUNKS)
    loader.set_epoch(0)
    it = iter(loader)
    next(it)  # workers started
    start, seen = time.perf_counter(), 0
    for batch in it:
        seen += len(batch["index"])
    return seen / (time.perf_counter() - start)


def train_rate(root: Path, run: Path, steps: int, device: str, workers: int, precision: str) -> float:
    from factory.training.loop import train
    from factory.training.spec import default_train_spec

    spec = default_train_spec(
        max_steps=steps, num_workers=workers, eval_every_epochs=1000, eval_max_datapoints=1000, precision=precision
    )
    result = train(root, run, spec, device=device, progress=False)
    emit("train", "train_total_seconds", result.seconds, "s", steps=steps, workers=workers)
    return result.images_per_s  # evaluation and checkpoint time excluded


def linear_baseline(dataset: str, split: str, train_rows: int = 30_000, val_rows: int = 10_000) -> dict[str, float]:
    """A logistic regression on the pixels' depth minus the gripper depth (the relation a grasp's success hangs on),
    from seeded samples of the split's parts: what a GQ-CNN should at least reach on the same split."""
    import numpy as np
    from sklearn.linear_model import LogisticRegression
    from sklearn.metrics import roc_auc_score

    from factory.datasets.dataset import Dataset
    from factory.training.data import labels_of

    ds = Dataset(dataset)
    train, val = ds.split(split)
    rng = np.random.default_rng(0)
    labels = labels_of(ds, float((ds.meta.get("config") or {}).get("quality", {}).get("label_threshold", 0.002)))

    def features(rows: np.ndarray) -> np.ndarray:
        rows = np.sort(rows)
        chunks = rows // ds.chunk
        parts = []
        for c in np.unique(chunks):
            start = int(c) * ds.chunk
            stop = min(start + ds.chunk, ds.num_datapoints)
            sel = rows[chunks == c] - start
            image = ds.read("depth_ims_tf_table", start, stop)[sel][..., 0]
            depth = ds.read("hand_poses", start, stop)[sel][:, 2]
            parts.append((image - depth[:, None, None]).reshape(len(sel), -1))
        return np.concatenate(parts)

    tr = np.sort(rng.choice(train, min(train_rows, len(train)), replace=False))
    va = np.sort(rng.choice(val, min(val_rows, len(val)), replace=False))
    model = LogisticRegression(max_iter=300).fit(features(tr), labels[tr])
    p = model.predict_proba(features(va))[:, 1]
    return {"auc": float(roc_auc_score(labels[va], p)), "accuracy": float(((p >= 0.5) == labels[va]).mean())}


def learn(dataset: str, run: str) -> None:
    from factory.training import run_files as rf
    from factory.training.evaluate import evaluate_run

    record = rf.read_record(Path(run))
    rows = rf.read_metrics(Path(run))
    if rows:
        last = rows[-1]
        emit("train", "learn_steps", last["step"], "steps", epochs=last["epoch"], split=record["spec"]["split"])
    # Only the run's own split: another split's validation part may hold datapoints (or objects) it trained on.
    for split in (record["spec"]["split"],):
        result = evaluate_run(run, dataset, split=split)
        m = result["metrics"]
        tag = {"split": split, "trained_on": record["spec"]["split"], "datapoints": m["count"]}
        emit("train", "learn_val_accuracy", m["accuracy"], "fraction", **tag)
        emit("train", "learn_val_baseline_accuracy", m["baseline_accuracy"], "fraction", **tag)
        emit("train", "learn_val_auc", m["auc"] if m["auc"] is not None else float("nan"), "auc", **tag)
        linear = linear_baseline(dataset, split)
        emit("train", "linear_baseline_val_auc", linear["auc"], "auc", split=split, features="depth - gripper depth")
        emit("train", "linear_baseline_val_accuracy", linear["accuracy"], "fraction", split=split)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=40, help="Steps for the model and train figures.")
    parser.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    parser.add_argument(
        "--precision", default="auto", choices=PRECISIONS, help="The training spec's precision (CPU only)."
    )
    parser.add_argument("--model-only", action="store_true", help="Only the model figure (no dataset, no loader).")
    parser.add_argument("--learn", metavar="DATASET", help="Report what RUN learned on DATASET instead.")
    parser.add_argument("--run", help="The training run folder for --learn.")
    args = parser.parse_args()
    if args.learn:
        if not args.run:
            parser.error("--learn needs --run")
        learn(args.learn, args.run)
        return

    import torch
    from bench_reader import build

    device = torch.device(args.device)
    native = device.type == "cuda" or native_bf16()
    rates = {}
    for precision in ("fp32", "bf16"):
        steps = args.steps if precision == "fp32" or native else max(2, args.steps // 10)
        rates[precision] = model_rate(args.device, steps, precision)
        tags = {"batch": BATCH, "device": args.device, "precision": precision, "steps": steps}
        emit("train", "model_images_per_s", rates[precision], "images/s", native_bf16=native, **tags)
    emit("train", "model_bf16_vs_fp32", rates["bf16"] / rates["fp32"], "ratio", native_bf16=native, device=args.device)
    if device.type == "cpu":
        # A step's multiply-adds: the forward's, and about as many again for each of the input and weight gradients.
        from workers.learning.gqcnn import GQCNN

        flops = 3 * 2 * gqcnn_macs(GQCNN())
        ceiling = conv_flops_per_s(BATCH) / flops
        tags = {"batch": BATCH, "precision": "fp32", "gflop_per_image": flops / 1e9}
        emit("train", "model_fp32_ceiling_images_per_s", ceiling, "images/s", **tags)
        emit("train", "model_fp32_vs_ceiling", rates["fp32"] / ceiling, "ratio", **tags)
    if args.model_only:
        return
    precision = resolve_precision(args.precision, device)
    model = rates[precision]
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "ds"
        build(root)
        for workers in (0, 2):
            emit("train", "loader_images_per_s", loader_rate(root, workers), "images/s", workers=workers)
        for workers in (0, 2):
            rate = train_rate(root, Path(tmp) / f"run{workers}", args.steps, args.device, workers, precision)
            tags = {"steps": args.steps, "device": args.device, "workers": workers, "precision": precision}
            emit("train", "train_images_per_s", rate, "images/s", **tags)
            emit("train", "train_vs_model", rate / model, "ratio", target=0.8, **tags)


if __name__ == "__main__":
    main()
