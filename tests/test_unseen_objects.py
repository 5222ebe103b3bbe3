"""The figure that does not flatter: accuracy on objects a run never trained on, in its record, metrics, card and
`factory evaluate`, counted against the datasets' own object tables (tests/conftest.py write_separable: object
``o<i>`` holds rows [50 i, 50 i + 50); the object-wise split trains on o0…o18 and validates on o19…o23)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import write_separable

from factory.cli import cli
from factory.core.formats import DamagedRecord, read_file
from factory.core.locking import OutputLocked, folder_lock
from factory.core.run_records import EvaluationRecord
from factory.datasets.dataset import open_dataset
from factory.training import run_files as rf
from factory.training.data import row_object_keys, unseen_positions
from factory.training.evaluate import evaluate_run, format_evaluation, record_evaluation
from factory.training.loop import train
from factory.training.report import read_evaluations
from factory.training.spec import default_train_spec

ROWS_PER_OBJECT, OBJECTS = 50, 24
TRAIN_OBJECTS = 19  # write_separable: objects < int(0.8 * 24)


def quick(split: str):
    return default_train_spec(
        batch_size=64, num_workers=0, max_steps=2, eval_every_epochs=1.0, split=split, model={"variant": "head"}
    )


@pytest.fixture(scope="module")
def runs(separable_dataset, tmp_path_factory) -> dict[str, Path]:
    """One short run on each of the two splits of the separable dataset."""
    root = tmp_path_factory.mktemp("unseen")
    out = {}
    for split in ("object_wise", "image_wise"):
        out[split] = root / split
        train(separable_dataset, out[split], quick(split), progress=False)
    return out


@pytest.fixture(scope="module")
def other_dataset(tmp_path_factory) -> Path:
    """The separable dataset made again with another seed: another version, the same object names."""
    root = tmp_path_factory.mktemp("separable-other") / "ds"
    write_separable(root, seed=4)
    return root


def test_object_keys_follow_the_shard_table_and_unseen_rows_are_those_of_new_objects(separable_dataset):
    keys = row_object_keys(open_dataset(separable_dataset))
    expected = np.array([f"id:o{i // ROWS_PER_OBJECT}" for i in range(OBJECTS * ROWS_PER_OBJECT)], dtype=object)
    np.testing.assert_array_equal(keys, expected)
    rows = np.array([0, 49, 50, 120, 1199])  # objects o0, o0, o1, o2, o23
    np.testing.assert_array_equal(unseen_positions(keys, rows, {"id:o0", "id:o2"}), [2, 4])


def test_generated_objects_are_keyed_by_their_meshes_content_hash(tiny_dataset):
    ds = open_dataset(tiny_dataset)
    keys = row_object_keys(ds)
    filled = [(row, manifest) for row, manifest in ds.manifests() if row.count]  # a pose may have no grasp
    assert filled
    for row, manifest in filled:
        assert manifest is not None
        assert set(keys[row.start : row.start + row.count]) == {f"sha256:{manifest.content_hash}"}


def test_an_object_wise_run_records_and_leads_with_its_unseen_objects(runs, separable_dataset):
    run = runs["object_wise"]
    record = rf.read_record(run)
    objects = record["dataset"]["objects"]
    unseen_rows = (OBJECTS - TRAIN_OBJECTS) * ROWS_PER_OBJECT
    assert {k: objects[k] for k in ("train", "val", "val_unseen", "val_unseen_datapoints")} == {
        "train": TRAIN_OBJECTS,
        "val": OBJECTS - TRAIN_OBJECTS,
        "val_unseen": OBJECTS - TRAIN_OBJECTS,
        "val_unseen_datapoints": unseen_rows,
    }
    assert rf.read_objects(run, record) == sorted(f"id:o{i}" for i in range(TRAIN_OBJECTS))
    rows = rf.read_metrics(run)
    assert rows and all(r["val_unseen_count"] == r["val_count"] == unseen_rows for r in rows)
    assert rows[-1]["val_unseen_accuracy"] == rows[-1]["val_accuracy"]  # every validation object is unseen
    card = (run / rf.CARD).read_text()
    assert card.index("## On objects never seen in training") < card.index("## On the validation part")
    assert "| validation part, split `object_wise` | final (step 2) |" in card
    result = evaluate_run(run, separable_dataset)
    assert result["unseen"]["objects"] == OBJECTS - TRAIN_OBJECTS
    assert result["unseen"]["metrics"]["count"] == unseen_rows == result["metrics"]["count"]
    assert (
        format_evaluation(result)
        .splitlines()[3]
        .startswith(
            f"unseen     {result['unseen']['metrics']['accuracy']:.2%} accuracy on the {unseen_rows:,} datapoints of 5 "
        )
    )


def test_an_image_wise_run_says_it_has_no_unseen_objects(runs, separable_dataset):
    run = runs["image_wise"]
    objects = rf.read_record(run)["dataset"]["objects"]
    assert (objects["train"], objects["val_unseen"], objects["val_unseen_datapoints"]) == (OBJECTS, 0, 0)
    assert all(r["val_unseen_count"] == 0 and r["val_unseen_accuracy"] is None for r in rf.read_metrics(run))
    assert "None measured yet. Split `image_wise` validates on images of the 24 objects" in (run / rf.CARD).read_text()
    # The object-wise split's validation objects were trained on, image by image: none is unseen by this run.
    result = evaluate_run(run, separable_dataset, split="object_wise")
    assert result["unseen"]["objects"] == 0 and result["unseen"]["metrics"] is None
    assert "unseen     none: the run trained on every one of the 5 objects evaluated" in format_evaluation(result)


def test_on_another_dataset_unseen_objects_come_from_the_runs_objects_file(runs, other_dataset, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(runs["object_wise"], run)
    result = evaluate_run(run, other_dataset, split="image_wise")
    val = open_dataset(other_dataset).split("image_wise")[1]
    new = val // ROWS_PER_OBJECT >= TRAIN_OBJECTS  # o19…o23: the names the run never trained on
    assert not result["same_dataset"] and result["metrics"]["count"] == len(val)
    assert result["unseen"]["objects"] == len(set(val[new] // ROWS_PER_OBJECT)) == OBJECTS - TRAIN_OBJECTS
    assert result["unseen"]["metrics"]["count"] == int(new.sum())
    kept = record_evaluation(result)
    assert kept.parent == run / rf.EVALUATIONS and json.loads(kept.read_text())["unseen"] == result["unseen"]
    card = (run / rf.CARD).read_text()
    assert f"| `factory evaluate`: {result['dataset']} version `{result['dataset_version']}`, split" in card
    # The kept file is a typed record; one whose figures disagree with its confusion matrix is refused, naming the
    # field, and the card leaves it out.
    assert read_file(EvaluationRecord, kept).unseen.objects == OBJECTS - TRAIN_OBJECTS
    tampered = json.loads(kept.read_text())
    accuracy = tampered["unseen"]["metrics"]["accuracy"]
    tampered["unseen"]["metrics"]["accuracy"] = accuracy + 0.25 if accuracy < 0.5 else accuracy - 0.25
    (run / rf.EVALUATIONS / "tampered.json").write_text(json.dumps(tampered))
    with pytest.raises(DamagedRecord, match=r"unseen\.metrics: Value error, accuracy"):
        read_file(EvaluationRecord, run / rf.EVALUATIONS / "tampered.json")
    assert [e.dataset_version for e in read_evaluations(run)] == [result["dataset_version"]]
    (run / rf.EVALUATIONS / "tampered.json").unlink()
    # While a training driver holds the run, the result is printed but not kept.
    with folder_lock(run, "factory train"), pytest.raises(OutputLocked):
        record_evaluation(result)
    # The objects file is checked against the record: an edited one is refused, naming both.
    (run / rf.OBJECTS_FILE).write_text(json.dumps({"format_version": 1, "train": ["id:o0"]}))
    with pytest.raises(rf.DamagedRun, match="hash to another digest than train.json records"):
        evaluate_run(run, other_dataset, split="image_wise")
    # A run from before the record: unseen objects are not known on another dataset, and said so.
    record = rf.read_record(run)
    del record["dataset"]["objects"]
    rf.write_record(run, record)
    (run / rf.OBJECTS_FILE).unlink()
    old = evaluate_run(run, other_dataset, split="image_wise")
    assert old["unseen"]["objects"] is None and "predates objects.json" in format_evaluation(old)


def test_a_resume_fills_in_the_objects_record_of_an_older_run(runs, separable_dataset, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(runs["object_wise"], run)
    expected = rf.read_record(run)["dataset"]["objects"]
    record = rf.read_record(run)
    del record["dataset"]["objects"]
    rf.write_record(run, record)
    (run / rf.OBJECTS_FILE).unlink()
    train(separable_dataset, run, quick("object_wise"), resume=True, progress=False)
    assert rf.read_record(run)["dataset"]["objects"] == expected
    assert rf.read_objects(run, rf.read_record(run)) == sorted(f"id:o{i}" for i in range(TRAIN_OBJECTS))


def test_an_edited_objects_digest_is_refused_on_the_runs_own_dataset(runs, separable_dataset, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(runs["object_wise"], run)
    record = rf.read_record(run)
    record["dataset"]["objects"]["train_sha256"] = "0" * 64
    rf.write_record(run, record)
    with pytest.raises(rf.RunError, match="hold objects of digest [0-9a-f]{64}, but train.json records 0{64}"):
        evaluate_run(run, separable_dataset)


def test_cli_evaluate_records_unless_told_not_to(runs, other_dataset, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(runs["image_wise"], run)
    runner = CliRunner()
    args = ["evaluate", str(run), str(other_dataset), "--no-progress"]
    plain = runner.invoke(cli, [*args, "--no-record"])
    assert plain.exit_code == 0, plain.output
    assert plain.stdout.splitlines()[3].startswith("unseen     none: the run trained on every one of the 24 objects")
    assert not (run / rf.EVALUATIONS).exists()
    kept = runner.invoke(cli, args)
    assert kept.exit_code == 0, kept.output
    assert "recorded in" in kept.stderr and len(list((run / rf.EVALUATIONS).glob("*.json"))) == 1
