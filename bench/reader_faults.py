"""Reader-side chaos: hostile edits to a finished dataset, job output or training run, and what every command that
reads them does. The other half of ``bench/chaos.py`` (which damages a job while it runs): here nothing runs while
the damage is made, and every reader must refuse it, naming what and why, rather than give a result.

1. Setup: a small job (the smoke preset with fewer objects, grasps and images) run twice, as Zarr and as HDF5
   shards; the Zarr job merged in the shard layout and the concatenated one, the HDF5 job into an HDF5 dataset
   (virtual datasets over the job's shard files); a short training run on the shard-layout dataset.
2. Cases, each on fresh copies: the HDF5 dataset copied without its job, and a job shard edited in place with
   h5py; split files swapped (merged and imported datasets); δ edited in dataset.json; the labels of the
   concatenated layout rewritten with zarr; train.json's split edited; a checkpoint with a NaN weight, with
   ``im_std`` 0, and linked to ``/dev/zero``; two datasets with the same statistics and other splits, diffed.
3. Every command of a case runs as a subprocess under ``--timeout`` and an address-space limit (so a reader that
   reads ``/dev/zero`` stops at ``--memory-gb`` instead of taking the machine), and is classed:

   - ``survived``: refused (exit 1, 3 or 4) with a message and no traceback; for ``diff``, the difference shown;
   - ``wrong``: exit 0 with a result (``diff``: says the content is the same);
   - ``unclear``: a traceback, a crash or another exit code;
   - ``hung``: past the timeout (or killed at the memory limit).

Figures as JSON lines: one per command (``case``, ``command``, ``outcome``, ``exit``), then ``cases_tried``,
``survived``, ``wrong``, ``unclear``, ``hung``. Run it from an older source tree (copy this file there) for the
"before" figures.

Usage: ``python bench/reader_faults.py --work DIR [--timeout 300] [--memory-gb 8] [--keep]``.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import resource
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

from common import emit

JOB = {
    "name": "reader-faults",
    "seed": 197561,
    "objects": {"source": "procedural", "count": 3, "families": ["bottle", "can", "mug"]},
    "stable_poses": {"max_per_object": 2},
    "grasps": {"target_num_grasps": 30, "num_candidates": 200},
    "camera": {"images_per_stable_pose": 4},
    "scheduler": {"num_cpus": 2},
}
REFUSED = (1, 3, 4)


def factory(*args: str) -> list[str]:
    return [sys.executable, "-m", "factory", *args]


def run(args: list[str], timeout: float, memory_gb: float) -> tuple[int | None, str]:
    """(exit code or None when it hung or hit the memory limit, stdout + stderr)."""

    def limit() -> None:
        cap = int(memory_gb * 2**30)
        resource.setrlimit(resource.RLIMIT_AS, (cap, cap))

    try:
        done = subprocess.run(args, capture_output=True, text=True, timeout=timeout, preexec_fn=limit)
    except subprocess.TimeoutExpired as exc:
        out = (exc.stdout or b"").decode() if isinstance(exc.stdout, bytes) else (exc.stdout or "")
        return None, out
    text = done.stdout + done.stderr
    if done.returncode < 0 or "MemoryError" in text or "_ArrayMemoryError" in text:
        return None, text
    return done.returncode, text


def classify(rc: int | None, text: str, expect: str) -> str:
    if rc is None:
        return "hung"
    if "Traceback (most recent call last)" in text:
        return "unclear"
    if expect == "content differs":  # diff exits 0 either way: what it says is the result
        return "wrong" if rc == 0 and "\ncontent: same" in text else ("survived" if rc == 0 else "unclear")
    if rc == 0:
        return "wrong"
    return "survived" if rc in REFUSED else "unclear"


def checked(args: list[str], timeout: float, what: str) -> None:
    done = subprocess.run(args, capture_output=True, text=True, timeout=timeout)
    if done.returncode != 0:
        sys.exit(f"reader_faults: {what} failed (exit {done.returncode}):\n{done.stdout[-2000:]}{done.stderr[-2000:]}")


def setup(work: Path, timeout: float) -> dict[str, Path]:
    spec = work / "job.json"
    spec.write_text(json.dumps(JOB))
    h5spec = work / "job-h5.json"
    h5spec.write_text(json.dumps({**JOB, "storage": {"format": "hdf5"}}))
    paths = {
        "job": work / "job",
        "h5job": work / "h5job",
        "ds": work / "ds",
        "cat": work / "ds-cat",
        "h5": work / "ds-h5",
        "run": work / "run",
    }
    checked(factory("run", str(spec), "--out", str(paths["job"]), "--no-progress"), timeout, "the job")
    checked(factory("run", str(h5spec), "--out", str(paths["h5job"]), "--no-progress"), timeout, "the HDF5 job")
    checked(factory("merge", str(paths["job"]), "--dataset", str(paths["ds"]), "--no-progress"), timeout, "merge")
    checked(
        factory(
            "merge", str(paths["job"]), "--dataset", str(paths["cat"]), "--layout", "concatenated", "--no-progress"
        ),
        timeout,
        "the concatenated merge",
    )
    checked(
        factory("merge", str(paths["h5job"]), "--dataset", str(paths["h5"]), "--format", "hdf5", "--no-progress"),
        timeout,
        "the HDF5 merge",
    )
    checked(
        factory(
            "train",
            str(paths["ds"]),
            "--out",
            str(paths["run"]),
            "--config",
            "gqcnn-quick",
            "--max-steps",
            "4",
            "--no-progress",
        ),
        timeout,
        "training",
    )
    return paths


def copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)  # real copies of hard-linked files
    return dst


def edit_json(path: Path, edit: Callable[[dict], None]) -> None:
    record = json.loads(path.read_text())
    edit(record)
    path.write_text(json.dumps(record))


def swap(ds: Path, split: str) -> None:
    folder = ds / "splits" / split
    (folder / "train_indices.npy").rename(folder / "tmp.npy")
    (folder / "val_indices.npy").rename(folder / "train_indices.npy")
    (folder / "tmp.npy").rename(folder / "val_indices.npy")


def edited_checkpoint(run: Path, dst: Path, edit: Callable[[dict], None]) -> Path:
    from safetensors.torch import load_file, save_file

    out = copy(run, dst)
    path = out / "checkpoints" / "best.safetensors"
    with open(path, "rb") as f:
        metadata = json.loads(f.read(int.from_bytes(f.read(8), "little")))["__metadata__"]
    tensors = load_file(path)
    edit(tensors)
    save_file(tensors, path, metadata=metadata)
    return out


def cases(p: dict[str, Path], work: Path) -> list[tuple[str, Callable[[], list[tuple[list[str], str]]]]]:
    """(name, make): make damages fresh copies and returns the commands to run on them, each with what to expect
    ('refused' or 'content differs')."""
    quick = ["--config", "gqcnn-quick", "--max-steps", "1", "--no-progress"]

    def hdf5_moved() -> list[tuple[list[str], str]]:
        # One level deeper: its virtual datasets' relative paths (../h5job/…) no longer reach the job.
        alone = copy(p["h5"], work / "elsewhere" / "h5-alone")
        return [
            (factory("stats", str(alone)), "refused"),
            (factory("train", str(alone), "--out", str(work / "r-h5-alone"), *quick), "refused"),
            (factory("export", str(alone), str(work / "x-h5-alone")), "refused"),
        ]

    def hdf5_edited() -> list[tuple[list[str], str]]:
        import h5py
        import numpy as np

        rows = json.loads((p["h5"] / "dataset.json").read_text())["shards"]
        first = next(r["shard_id"] for r in rows if r["count"])
        # In the job itself (the last case to use it): the dataset's virtual datasets read it.
        with h5py.File(p["h5job"] / "shards" / f"{first}.h5", "r+") as f:
            f["robust_ferrari_canny"][0] += np.float32(0.01)
        return [
            (factory("stats", str(p["h5"])), "refused"),
            (factory("train", str(p["h5"]), "--out", str(work / "r-h5-e"), *quick), "refused"),
        ]

    def swapped_splits() -> list[tuple[list[str], str]]:
        ds = copy(p["ds"], work / "ds-swap")
        swap(ds, "image_wise")
        return [
            (factory("train", str(ds), "--out", str(work / "r-swap"), *quick), "refused"),
            (factory("evaluate", str(p["run"]), str(ds), "--no-progress"), "refused"),
        ]

    def imported_swapped() -> list[tuple[list[str], str]]:
        checked(factory("export", str(p["ds"]), str(work / "gq")), 600, "export")
        checked(factory("import", str(work / "gq"), "--dataset", str(work / "imp"), "--no-progress"), 600, "import")
        swap(work / "imp", "image_wise")
        return [
            (factory("audit", str(work / "imp"), "--no-progress"), "refused"),
            (factory("train", str(work / "imp"), "--out", str(work / "r-imp"), *quick), "refused"),
        ]

    def threshold_edited() -> list[tuple[list[str], str]]:
        ds = copy(p["ds"], work / "ds-delta")
        edit_json(ds / "dataset.json", lambda m: m["config"]["quality"].update(label_threshold=0.0005))
        return [
            (factory("stats", str(ds)), "refused"),
            (factory("train", str(ds), "--out", str(work / "r-delta"), *quick), "refused"),
        ]

    def labels_rewritten() -> list[tuple[list[str], str]]:
        import numpy as np
        import zarr

        ds = copy(p["cat"], work / "cat-labels")
        eps = zarr.open_group(str(ds / "data.zarr"), mode="r+", use_consolidated=False)["robust_ferrari_canny"]
        eps[...] = np.where(np.asarray(eps[...]) > 0, np.float32(0), np.float32(0.01))
        return [
            (factory("stats", str(ds)), "refused"),
            (factory("train", str(ds), "--out", str(work / "r-labels"), *quick), "refused"),
        ]

    def train_json_split() -> list[tuple[list[str], str]]:
        run = copy(p["run"], work / "run-split")
        record = json.loads((run / "train.json").read_text())
        other = "object_wise" if record["spec"]["split"] != "object_wise" else "image_wise"
        edit_json(run / "train.json", lambda r: r["spec"].update(split=other))
        return [(factory("evaluate", str(run), str(p["ds"]), "--no-progress"), "refused")]

    def checkpoint_nan() -> list[tuple[list[str], str]]:
        nan = float("nan")
        run = edited_checkpoint(p["run"], work / "run-nan", lambda t: t["model.conv1_1.weight"].view(-1)[0].fill_(nan))
        return [(factory("evaluate", str(run), str(p["ds"]), "--no-progress"), "refused")]

    def checkpoint_std() -> list[tuple[list[str], str]]:
        run = edited_checkpoint(p["run"], work / "run-std", lambda t: t["model.im_std"].fill_(0.0))
        return [(factory("evaluate", str(run), str(p["ds"]), "--no-progress"), "refused")]

    def checkpoint_device() -> list[tuple[list[str], str]]:
        run = copy(p["run"], work / "run-dev")
        best = run / "checkpoints" / "best.safetensors"
        best.unlink()
        os.symlink("/dev/zero", best)
        return [(factory("evaluate", str(run), str(p["ds"]), "--no-progress"), "refused")]

    def same_stats_other_data() -> list[tuple[list[str], str]]:
        other = work / "ds-other-split"
        checked(
            factory("merge", str(p["job"]), "--dataset", str(other), "--train-pct", "0.5", "--no-progress"),
            600,
            "the re-split merge",
        )
        return [(factory("diff", str(p["ds"]), str(other)), "content differs")]

    return [
        ("hdf5 dataset copied without its job", hdf5_moved),
        ("hdf5 job shard edited in place", hdf5_edited),
        ("split files swapped", swapped_splits),
        ("split files of an import swapped", imported_swapped),
        ("label threshold edited in dataset.json", threshold_edited),
        ("concatenated labels rewritten with zarr", labels_rewritten),
        ("train.json split edited", train_json_split),
        ("checkpoint with a NaN weight", checkpoint_nan),
        ("checkpoint with im_std 0", checkpoint_std),
        ("checkpoint linked to /dev/zero", checkpoint_device),
        ("same statistics, other splits: diff", same_stats_other_data),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", type=Path, required=True, help="working folder, new or empty")
    parser.add_argument("--timeout", type=float, default=300.0, help="seconds any one command may take")
    parser.add_argument("--memory-gb", type=float, default=8.0, help="address space any one command may use")
    parser.add_argument("--keep", action="store_true", help="keep the working folder")
    args = parser.parse_args()
    work = args.work.resolve()
    if work.exists() and any(work.iterdir()):
        sys.exit(f"reader_faults: {work} is not empty; give a new folder")
    work.mkdir(parents=True, exist_ok=True)
    tally: collections.Counter[str] = collections.Counter()
    try:
        paths = setup(work, args.timeout)
        for name, make in cases(paths, work):
            for command, expect in make():
                rc, text = run(command, args.timeout, args.memory_gb)
                outcome = classify(rc, text, expect)
                tally[outcome] += 1
                shown = " ".join(Path(a).name if a.startswith(str(work)) else a for a in command[2:])
                last = text.strip().splitlines()[-1] if text.strip() else ""
                emit(
                    "reader_faults",
                    "command",
                    1,
                    "command",
                    case=name,
                    command=shown,
                    outcome=outcome,
                    exit=rc,
                    said=last[:300],
                )
                print(f"{outcome:9s} {name}: {shown} → {last[:160]}", file=sys.stderr)
        for key in ("survived", "wrong", "unclear", "hung"):
            emit("reader_faults", key, tally[key], "commands")
        emit("reader_faults", "cases_tried", sum(tally.values()), "commands")
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
