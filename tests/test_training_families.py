"""Training without some object families (`exclude_families`), for benchmarks on families never seen."""

from __future__ import annotations

import numpy as np
import pytest

from factory.core.spec_files import SpecError
from factory.datasets.dataset import open_dataset
from factory.training.data import TrainingDataError, load_split, row_families
from factory.training.spec import default_train_spec

HEAD = {"variant": "head"}  # gqcnn HEAD's network: a third of the paper's, the same loop


def test_excluded_families_leave_both_parts_of_the_split(tiny_dataset) -> None:
    ds = open_dataset(tiny_dataset)
    families = row_families(ds)
    assert families is not None
    present = sorted(set(families))
    assert len(present) >= 2, present  # the tiny job has objects of several families
    left_out = present[0]
    full = load_split(ds, "image_wise")
    split = load_split(ds, "image_wise", exclude_families=[left_out])
    for part, whole in ((split.train, full.train), (split.val, full.val)):
        assert not (families[part] == left_out).any()
        # Exactly the rows of the other families remain, in order.
        np.testing.assert_array_equal(part, whole[families[whole] != left_out])
    assert len(split.train) + len(split.val) == int((families != left_out).sum())


def test_unknown_families_are_refused_naming_the_datasets_families(tiny_dataset) -> None:
    ds = open_dataset(tiny_dataset)
    present = ", ".join(sorted(set(row_families(ds))))
    with pytest.raises(
        TrainingDataError, match=rf"cannot exclude families teapot: not in the dataset \(its families: {present}\)"
    ):
        load_split(ds, "image_wise", exclude_families=["teapot"])


def test_the_spec_takes_a_list_of_families_and_refuses_a_bare_name_or_a_repeat() -> None:
    assert default_train_spec(exclude_families=["mug", "tool"]).exclude_families == ("mug", "tool")
    assert default_train_spec().exclude_families == ()
    # A bare string is not read as its letters ("m", "u", "g").
    with pytest.raises(SpecError, match=r"exclude_families: Input should be a valid tuple"):
        default_train_spec(exclude_families="mug")
    with pytest.raises(SpecError, match="exclude_families names mug more than once"):
        default_train_spec(exclude_families=["mug", "tool", "mug"])


def test_a_run_without_a_family_neither_trains_nor_validates_nor_is_evaluated_on_it(separable_dataset, tmp_path):
    """The rows the run uses are the dataset's own rows of the other families: counted from its shard table, they
    are what train.json records, what every evaluation counts, and what the number of steps follows from."""
    import json
    import math

    from factory.training.evaluate import evaluate_run
    from factory.training.loop import train
    from factory.training.run_files import RunError

    ds = open_dataset(separable_dataset)
    families = row_families(ds)
    assert families is not None and set(families) == {"pit", "bump"}
    whole_train, whole_val = ds.split("image_wise")
    train_rows, val_rows = int((families[whole_train] == "pit").sum()), int((families[whole_val] == "pit").sum())
    assert 0 < train_rows < len(whole_train) and 0 < val_rows < len(whole_val)
    spec = default_train_spec(
        batch_size=64, num_workers=0, epochs=1, eval_every_epochs=1.0, exclude_families=["bump"], model=HEAD
    )
    result = train(separable_dataset, tmp_path / "run", spec, progress=False)
    record = json.loads((tmp_path / "run" / "train.json").read_text())
    assert (record["dataset"]["train"], record["dataset"]["val"]) == (train_rows, val_rows)
    assert result.steps == math.ceil(train_rows / 64)
    metrics = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert metrics and all(m["val_count"] == val_rows for m in metrics)
    own = evaluate_run(tmp_path / "run", separable_dataset)
    assert own["metrics"]["count"] == val_rows and own["excluded_families"] == ["bump"]
    assert set(own["per_family"]) == {"pit"}
    every = evaluate_run(tmp_path / "run", separable_dataset, exclude_families=())
    assert every["metrics"]["count"] == len(whole_val) and set(every["per_family"]) == {"pit", "bump"}
    # A run from before the fix (no planning record) trained on every family: a resume is refused, not continued
    # on other rows.
    record = json.loads((tmp_path / "run" / "train.json").read_text())
    del record["planning"]
    (tmp_path / "run" / "train.json").write_text(json.dumps(record))
    with pytest.raises(RunError, match="trained before exclude_families applied to the rows"):
        train(separable_dataset, tmp_path / "run", spec.model_copy(update={"epochs": 2}), resume=True, progress=False)
