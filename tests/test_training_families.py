"""Training without some object families (`exclude_families`), for benchmarks on families never seen."""

from __future__ import annotations

import numpy as np
import pytest

from factory.dataset import open_dataset
from factory.training.data import TrainingDataError, load_split, row_families
from factory.training.spec import default_train_spec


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


def test_the_spec_takes_a_list_of_families() -> None:
    assert default_train_spec(exclude_families=["mug", "tool"]).exclude_families == ("mug", "tool")
    assert default_train_spec().exclude_families == ()
