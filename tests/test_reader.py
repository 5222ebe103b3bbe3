"""The PyTorch reader: items against the stored arrays, chunk-local reading, epoch orders, workers, ranks."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import seal_dataset, store_arrays
from torch.utils.data import DataLoader, default_collate

from factory.core.layout import ZARR_DATA
from factory.datasets.dataset import SPLIT_NAMES, Dataset, DatasetError, open_dataset, save_split
from factory.datasets.reader import (
    MIX_CHUNKS,
    ChunkShuffleSampler,
    GraspDataset,
    GroupBatchSampler,
    make_loader,
)

N, CHUNK = 2500, 1000  # three chunks, the last one short


def write_synthetic(
    root: Path, n: int = N, chunk: int = CHUNK, threshold: float | None = 0.003, quality_dtype=np.float32
) -> dict:
    """A merged-dataset folder with distinct, checkable values (ε stored as ``quality_dtype``); returns its arrays."""
    rng = np.random.default_rng(7)
    arrays = {
        "depth_ims_tf_table": (
            np.arange(n, dtype=np.float32)[:, None, None, None]
            + np.arange(32 * 32, dtype=np.float32).reshape(1, 32, 32, 1) / 4096
        ),
        "hand_poses": np.arange(n, dtype=np.float32)[:, None] * 10 + np.arange(7, dtype=np.float32),
        "robust_ferrari_canny": rng.choice(np.array([0.0, 0.001, 0.002, 0.003, 0.004, 0.01], quality_dtype), n),
        "obj_labels": (np.arange(n) // 100).astype(np.uint32),
    }
    store_arrays(root, arrays, chunk)
    order = rng.permutation(n)
    save_split(root, "image_wise", order[: int(0.8 * n)], order[int(0.8 * n) :])
    objects = np.unique(arrays["obj_labels"])
    in_train = np.isin(arrays["obj_labels"], objects[: int(0.8 * len(objects))])
    save_split(root, "object_wise", np.flatnonzero(in_train), np.flatnonzero(~in_train))
    meta = {
        "num_datapoints": n,
        "storage": {"format": "zarr", "path": ZARR_DATA, "chunk": chunk},
        "fields": {k: {"dtype": a.dtype.name, "shape": list(a.shape[1:])} for k, a in arrays.items()},
        "version_id": "synthetic",
    }
    if threshold is not None:
        meta["config"] = {"quality": {"label_threshold": threshold}}
    seal_dataset(root, meta)
    return arrays


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory) -> tuple[Path, dict]:
    root = tmp_path_factory.mktemp("reader") / "ds"
    return root, write_synthetic(root)


def check_batch(batch: dict, arrays: dict, threshold: float) -> None:
    idx = batch["index"].numpy()
    assert batch["image"].dtype == torch.float32 and batch["image"].shape == (len(idx), 1, 32, 32)
    assert batch["pose"].dtype == torch.float32 and batch["pose"].shape == (len(idx), 1)
    assert batch["label"].dtype == torch.int64 and batch["quality"].dtype == torch.float32
    np.testing.assert_array_equal(batch["image"].numpy(), arrays["depth_ims_tf_table"][idx].transpose(0, 3, 1, 2))
    np.testing.assert_array_equal(batch["pose"].numpy()[:, 0], arrays["hand_poses"][idx, 2])
    quality = arrays["robust_ferrari_canny"][idx]
    np.testing.assert_array_equal(batch["quality"].numpy(), quality)
    np.testing.assert_array_equal(batch["label"].numpy(), (quality > threshold).astype(np.int64))


def test_items_match_the_arrays(synthetic):
    root, arrays = synthetic
    ds = GraspDataset(root)
    train, val = Dataset(root).split("image_wise")
    assert len(ds) == len(train) and ds.threshold == 0.003  # the config's label_threshold
    np.testing.assert_array_equal(ds.indices, train)
    for i in (0, 1, 799, 800, len(ds) - 1, -1):
        item = ds[i]
        g = int(train[i])
        assert set(item) == {"image", "pose", "label", "quality", "index"}
        assert item["index"].dtype == torch.int64 and int(item["index"]) == g
        assert item["image"].shape == (1, 32, 32) and item["image"].dtype == torch.float32
        np.testing.assert_array_equal(item["image"].numpy(), arrays["depth_ims_tf_table"][g].transpose(2, 0, 1))
        assert item["pose"].shape == (1,) and float(item["pose"]) == arrays["hand_poses"][g, 2]
        q = arrays["robust_ferrari_canny"][g]
        assert item["quality"].shape == () and float(item["quality"]) == q
        assert item["label"].dtype == torch.int64 and int(item["label"]) == int(q > 0.003)
    equal = [i for i in range(len(ds)) if arrays["robust_ferrari_canny"][train[i]] == np.float32(0.003)]
    assert equal and not ds[equal]["label"].any()  # ε == δ is not positive
    item = ds[np.int64(3)]
    item["image"].zero_()  # items are copies: changing one leaves the cache intact
    assert float(ds[3]["image"][0, 0, 1]) == float(arrays["depth_ims_tf_table"][train[3], 0, 1, 0])
    batch = ds[[5, 1700, 3, 1999]]  # spans chunks, out of order
    check_batch(batch, arrays, 0.003)
    np.testing.assert_array_equal(batch["index"].numpy(), train[[5, 1700, 3, 1999]])
    with pytest.raises(IndexError, match=rf"item {len(ds)} out of range for {len(ds)} datapoints"):
        ds[len(ds)]


def test_plain_dataloader_collates_items(synthetic):
    root, arrays = synthetic
    ds = GraspDataset(root, part="val")
    loader = DataLoader(ds, batch_size=64)  # automatic batching: __getitems__ and the default collate_fn
    seen = []
    for batch in loader:
        check_batch(batch, arrays, 0.003)
        seen.append(batch["index"].numpy())
    np.testing.assert_array_equal(np.concatenate(seen), Dataset(root).split("image_wise")[1])
    items = [ds[i] for i in (0, 9, 499)]
    torch.testing.assert_close(default_collate(items), ds.batch([0, 9, 499]), rtol=0, atol=0)


def test_threshold_pose_columns_and_extra_fields(synthetic, tmp_path):
    root, arrays = synthetic
    bare = tmp_path / "bare"
    write_synthetic(bare, n=300, chunk=100, threshold=None)
    assert GraspDataset(bare).threshold == 0.002  # no config: Dex-Net's δ
    ds = GraspDataset(root, threshold=0.0015, pose_column=(2, 4))
    item = ds[10]
    g = int(item["index"])
    assert int(item["label"]) == int(arrays["robust_ferrari_canny"][g] > 0.0015)
    np.testing.assert_array_equal(item["pose"].numpy(), arrays["hand_poses"][g, [2, 4]])
    ds = GraspDataset(root, fields=("depth_ims_tf_table", "hand_poses", "robust_ferrari_canny", "obj_labels"))
    batch = ds[[0, 1, 2]]
    assert batch["obj_labels"].dtype == torch.int64
    np.testing.assert_array_equal(batch["obj_labels"].numpy(), arrays["obj_labels"][batch["index"].numpy()])


def test_bad_arguments_are_refused(synthetic):
    root, _ = synthetic
    with pytest.raises(ValueError, match="part"):
        GraspDataset(root, part="test")
    with pytest.raises(DatasetError, match="no split 'stable_pose_wise'"):
        GraspDataset(root, split="stable_pose_wise")
    with pytest.raises(DatasetError, match="no field 'binary_ims_tf'"):
        GraspDataset(root, fields=("binary_ims_tf", "hand_poses", "robust_ferrari_canny"))
    with pytest.raises(ValueError, match="pose_column"):
        GraspDataset(root, pose_column=7)
    with pytest.raises(ValueError, match="fork"):
        make_loader(root, num_workers=1, multiprocessing_context="fork")


def test_cache_decodes_each_chunk_once_in_a_sequential_pass(synthetic):
    root, _ = synthetic
    ds = GraspDataset(root)
    for i in range(len(ds)):
        ds[i]
    assert ds.chunk_loads == 3  # 2,500 rows in chunks of 1000
    ds = GraspDataset(root)
    order = ChunkShuffleSampler(ds, seed=3).order()
    for i in order.tolist():  # shuffled, but grouped by chunk
        ds[i]
    assert ds.chunk_loads == 3
    ds = GraspDataset(root)
    for i in np.random.default_rng(0).permutation(len(ds))[:200].tolist():  # what a plain RandomSampler would do
        ds[i]
    assert ds.chunk_loads > 50
    ds = GraspDataset(root)
    ds[np.random.default_rng(0).permutation(len(ds))[:200]]  # a batch touching all chunks: each decoded once
    assert ds.chunk_loads == 3
    loader = make_loader(root, batch_size=100, num_workers=0, mix_chunks=1)
    for e in range(2):
        loader.set_epoch(e)
        for _ in loader:
            pass
    assert loader.grasps.chunk_loads == 6  # once per chunk per epoch
    twin = copy.deepcopy(loader.grasps)  # what a worker receives: no cache, a fresh counter, no open handles
    assert twin.chunk_loads == 0 and not twin._cache and twin._ds._handles is None


def test_epoch_orders(synthetic):
    root, _ = synthetic
    ds = GraspDataset(root)
    chunks = ds.chunk_ids

    def order(seed, epoch):
        s = ChunkShuffleSampler(ds, seed=seed)
        s.set_epoch(epoch)
        return list(s)

    first = order(0, 0)
    assert len(first) == len(ds) and sorted(first) == list(range(len(ds)))
    runs = np.count_nonzero(np.diff(chunks[first])) + 1
    assert runs == 3  # every chunk's items come together
    assert order(0, 0) == first
    assert order(0, 1) != first and sorted(order(0, 1)) == sorted(first)
    assert order(1, 0) != first
    assert first != sorted(first)
    within = [i for i in first if chunks[i] == chunks[first[0]]]
    assert within != sorted(within)  # shuffled inside the chunk too
    assert list(ChunkShuffleSampler(ds, shuffle=False)) == list(range(len(ds)))
    starts = [order(0, e)[0] for e in range(6)]
    assert len({int(chunks[i]) for i in starts}) > 1  # the chunk order changes between epochs


def test_mixed_chunks_are_shuffled_together_in_windows(synthetic):
    root, _ = synthetic
    ds = GraspDataset(root)
    chunks = ds.chunk_ids  # 2,500 rows: chunks of 1000, 1000 and 500

    def order(mix, seed=0):
        return ChunkShuffleSampler(ds, seed=seed, mix_chunks=mix).order()

    plain = order(1)
    assert np.array_equal(plain, ChunkShuffleSampler(ds, seed=0).order())  # 1 is the order of earlier versions
    for mix in (2, 3, 50):
        o = order(mix)
        assert sorted(o.tolist()) == list(range(len(ds))) and np.array_equal(o, order(mix))
        assert not np.array_equal(o, order(mix, seed=1))
    # Two-chunk windows: the chunk that comes first in the shuffled order shares its window with the next, the last
    # is alone; inside the window the two chunks' items are interleaved.
    o = order(2)
    first = chunks[o[0]]
    rest = [c for c in np.unique(chunks) if c != first]
    sizes = {c: int(np.count_nonzero(chunks == c)) for c in np.unique(chunks)}
    for pair in ([first, rest[0]], [first, rest[1]]):
        n = sizes[pair[0]] + sizes[pair[1]]
        if set(chunks[o[:n]].tolist()) == set(pair):
            break
    else:
        raise AssertionError("the first window is not two whole chunks")
    assert np.count_nonzero(np.diff(chunks[o[:n]])) > 100  # interleaved, not one chunk after the other
    assert len(set(chunks[o[n:]].tolist())) == 1
    # One window over all: any 100 consecutive items touch every chunk.
    assert len(set(chunks[order(3)[:100]].tolist())) == 3
    with pytest.raises(ValueError, match="mix_chunks"):
        ChunkShuffleSampler(ds, mix_chunks=0)
    # The loader keeps a window and one batch's chunks decoded (here all three chunks, so over two epochs each is
    # decoded once), and every batch mixes the chunks; with windows of one chunk the batches do not mix.
    loader = make_loader(root, batch_size=100, num_workers=0, mix_chunks=3)
    for e in range(2):
        loader.set_epoch(e)
        for batch in loader:
            assert len(np.unique(batch["index"].numpy() // 1000)) == 3
    assert loader.grasps.cache_chunks == 6 and loader.grasps.chunk_loads == 3
    loader = make_loader(root, batch_size=100, num_workers=0, mix_chunks=1)
    assert loader.grasps.cache_chunks == 2
    assert max(len(np.unique(b["index"].numpy() // 1000)) for b in loader) == 2
    # By default a shuffled loader mixes as training does (512 chunks: here all three in every batch); val does not.
    loader = make_loader(root, batch_size=100, num_workers=0)
    assert loader.grasps.cache_chunks == 612 and loader.batches.sampler.mix_chunks == MIX_CHUNKS == 512
    assert min(len(np.unique(b["index"].numpy() // 1000)) for b in loader) == 3
    loader = make_loader(root, batch_size=100, num_workers=0, shuffle=False)
    assert loader.grasps.cache_chunks == 2 and loader.batches.sampler.mix_chunks == 1


def test_batches_come_in_plain_order_in_groups_that_stay_in_one_window():
    # 40 chunks of 10 rows, windows of 4 chunks (40 rows), batches of 7: some batches straddle two windows.
    ids = np.repeat(np.arange(40), 10)
    sampler = ChunkShuffleSampler(ids, seed=3, mix_chunks=4)
    order, windows = sampler.order(), sampler.windows()
    assert len(windows) == len(order) == 400
    # Each window is 4 whole chunks, consecutive in the order.
    for w in np.unique(windows):
        at = np.flatnonzero(windows == w)
        assert np.array_equal(at, np.arange(at[0], at[0] + 40)) and len(np.unique(ids[order[at]])) == 4
    batches = GroupBatchSampler(sampler, 7, group=3)
    groups = batches.groups()
    flat = [r for g in groups for r in g]
    # Plain order: batch k is positions [7k, 7k + 7) of the order, keyed (epoch, rank, k); the last one short.
    assert len(batches) == len(flat) == batches.batches_per_epoch == 58
    assert [r.key for r in flat] == [(0, 0, k) for k in range(58)]
    assert np.array_equal(np.concatenate([r.items for r in flat]), order)
    # A group holds at most 3 batches, all starting in the same window; a new window starts a new group.
    assert all(1 <= len(g) <= 3 and len({r.window for r in g}) == 1 for g in groups)
    assert all(r.window == windows[7 * r.key[2]] for r in flat)
    starts = {k for k in range(1, 58) if windows[7 * k] != windows[7 * (k - 1)]}
    assert starts <= {g[0].key[2] for g in groups}
    # So a group touches the chunks of its window and at most a batch's worth of the next one.
    for g in groups:
        touched = {int(ids[i]) for r in g for i in r.items}
        own = {int(ids[order[j]]) for j in np.flatnonzero(windows == g[0].window)}
        assert len(touched - own) <= 4
    # Resuming at batch 20 gives the rest of the same batches.
    batches.set_epoch(0, start=20)
    rest = [r for g in batches.groups() for r in g]
    assert len(batches) == 38 and [r.key for r in rest] == [r.key for r in flat[20:]]
    assert all(np.array_equal(a.items, b.items) for a, b in zip(rest, flat[20:], strict=True))
    short = GroupBatchSampler(ChunkShuffleSampler(ids, seed=3), 128, drop_last=True)
    assert short.batches_per_epoch == 3 and all(len(r.items) == 128 for g in short.groups() for r in g)


def test_two_workers_each_hold_about_a_window_and_decode_its_chunks_once(tmp_path):
    # 40 chunks of 50 rows in windows of 4: each window's groups are dealt to both workers in turn.
    root = tmp_path / "ds"
    write_synthetic(root, n=2000, chunk=50)
    loader = make_loader(root, batch_size=25, num_workers=0, mix_chunks=4, group=2)
    assert loader.grasps.cache_chunks == 4 + 4  # a window and the most one batch can add of the next
    workers = [copy.deepcopy(loader.grasps) for _ in range(2)]
    held = [0, 0]
    for k, group in enumerate(loader.batches.groups()):  # round-robin, as a DataLoader deals the groups out
        workers[k % 2].requested(group)
        held[k % 2] = max(held[k % 2], len(workers[k % 2]._cache))
    windows = len(np.unique(loader.batches.sampler.windows()))
    assert windows == 10
    # Both serve every window, and the cache holds a window and the next one's spill, so each worker decodes each
    # chunk about once (now and then a spilled chunk again): not once per group of a window it serves.
    for w in workers:
        assert 40 <= w.chunk_loads <= 40 + windows
    assert max(held) <= 8
    # With groups as long as a window's batches, each window goes to one worker: a worker decodes the 4 chunks of
    # each of its 5 windows, and at most the 4 chunks its last batch spills into the next (the other's) window.
    whole = make_loader(root, batch_size=25, num_workers=0, mix_chunks=4, group=1000)
    assert len(whole.batches.groups()) == windows
    workers = [copy.deepcopy(whole.grasps) for _ in range(2)]
    for k, group in enumerate(whole.batches.groups()):
        workers[k % 2].requested(group)
    assert all(20 <= w.chunk_loads <= 20 + 4 * 5 for w in workers)


def test_distributed_shares(synthetic):
    root, _ = synthetic
    ds = GraspDataset(root)
    n = len(ds)  # 2000
    for replicas in (2, 3, 7):
        for drop_last in (False, True):
            shares = []
            for rank in range(replicas):
                s = ChunkShuffleSampler(ds, seed=4, num_replicas=replicas, rank=rank, drop_last=drop_last)
                s.set_epoch(2)
                shares.append(list(s))
                assert len(shares[-1]) == len(s)
            sizes = {len(x) for x in shares}
            assert len(sizes) == 1  # equal shares, or DDP ranks fall out of step
            union = set().union(*map(set, shares))
            total = sum(map(len, shares))
            if drop_last:
                assert total == len(union) == n - n % replicas  # disjoint, the last few dropped
            else:
                assert union == set(range(n)) and total == -(-n // replicas) * replicas  # cover, few repeats
            if replicas == 2:
                assert total == len(union) == n and not set(shares[0]) & set(shares[1])
    with pytest.raises(ValueError, match=r"need num_replicas >= 1 and 0 <= rank < num_replicas \(got 2, 2\)"):
        ChunkShuffleSampler(ds, num_replicas=2, rank=2)


def test_loader_with_two_spawned_workers(synthetic):
    root, arrays = synthetic
    train = Dataset(root).split("image_wise")[0]
    loader = make_loader(root, "image_wise", "train", batch_size=128, num_workers=2, seed=5)
    assert loader.num_workers == 2 and loader.persistent_workers
    assert loader.multiprocessing_context.get_start_method() == "spawn"
    loader.grasps[0]  # the main process has open handles and a cache: the workers must not inherit them
    orders = []
    for epoch in (0, 1):
        loader.set_epoch(epoch)
        seen = []
        for batch in loader:
            check_batch(batch, arrays, 0.003)
            seen.append(batch["index"].numpy())
        assert len(seen) == len(loader) == 16
        got = np.concatenate(seen)
        np.testing.assert_array_equal(np.sort(got), train)  # every training index exactly once
        expected = [r.items for g in loader.batches.groups() for r in g]  # the same order, workers or not
        np.testing.assert_array_equal(got, train[np.concatenate(expected)])
        orders.append(got)
    assert not np.array_equal(orders[0], orders[1])


def test_val_part_and_other_splits_of_a_merged_dataset(tiny_dataset):
    view = Dataset(tiny_dataset)
    arrays = {k: view.read(k) for k in ("depth_ims_tf_table", "hand_poses", "robust_ferrari_canny")}
    for name in SPLIT_NAMES:
        train, val = view.split(name)
        for part, idx in (("train", train), ("val", val)):
            ds = GraspDataset(tiny_dataset, name, part)
            assert ds.threshold == 0.002 and len(ds) == len(idx)
            np.testing.assert_array_equal(ds.indices, idx)
            if len(ds):
                check_batch(ds[list(range(len(ds)))], arrays, 0.002)
    loader = make_loader(tiny_dataset, "object_wise", "val", batch_size=32, num_workers=0)
    got = np.concatenate([b["index"].numpy() for b in loader])
    np.testing.assert_array_equal(got, view.split("object_wise")[1])  # val: not shuffled, storage order
    loader = make_loader(tiny_dataset, "stable_pose_wise", "train", batch_size=32, num_workers=0, drop_last=True)
    assert all(len(b["index"]) == 32 for b in loader)


def test_hdf5_dataset_reads_like_zarr(tiny_job, tiny_dataset, tmp_path):
    from factory.datasets.merge import merge_job

    merge_job(str(tiny_job), tmp_path / "h5", fmt="hdf5", progress=False)
    h5, zr = GraspDataset(tmp_path / "h5", part="val"), GraspDataset(tiny_dataset, part="val")
    assert h5._ds.format == "hdf5" and len(h5) == len(zr) > 0
    items = list(range(len(h5)))
    torch.testing.assert_close(h5[items], zr[items], rtol=0, atol=0)
    assert h5.chunk_loads == zr.chunk_loads == len(np.unique(h5.chunk_ids))


def test_parts_slice_as_tfds_and_hugging_face_write_them(synthetic):
    """train[:10%], val[100:200], train[-5%:]: slices of the part's sorted indices, percentages rounded half up;
    make_loader shuffles a sliced train part as the whole one. Other forms are refused naming the accepted ones."""
    root, _ = synthetic
    train, val = Dataset(root).split("image_wise")
    assert len(train) == 2000 and len(val) == 500
    for part, want in (
        ("train[:10%]", train[:200]),
        ("train[10%:20%]", train[200:400]),
        ("train[-5%:]", train[-100:]),
        ("val[100:200]", val[100:200]),
        ("val[:]", val),
        ("val[:1%]", val[:5]),
    ):
        np.testing.assert_array_equal(GraspDataset(root, part=part).indices, want, err_msg=part)
    loader = make_loader(root, "image_wise", "train[:10%]", batch_size=64, num_workers=0)
    got = np.concatenate([b["index"].numpy() for b in loader])
    assert sorted(got.tolist()) == train[:200].tolist() and got.tolist() != train[:200].tolist()  # shuffled
    for bad in ("test", "train[1:2:3]", "train[:x]", "train[:10%", "Train"):
        with pytest.raises(ValueError, match=r"optionally sliced \(train\[:10%\], val\[100:200\]\)"):
            GraspDataset(root, part=bad)


def test_ray_data_gives_the_loaders_rows(ray_session, tiny_dataset):
    """`read_grasps` on the session's Ray: every row of the part once, each as GraspDataset gives it (a slice too)."""
    from factory.datasets.ray_dataset import chunk_runs, read_grasps

    assert chunk_runs(np.array([0, 0, 1, 3, 3, 3])) == [(0, 2), (2, 3), (3, 6)]
    assert chunk_runs(np.array([], dtype=np.int64)) == []
    for part in ("val", "train[:50%]"):
        expected = GraspDataset(tiny_dataset, "image_wise", part)
        batches = list(read_grasps(tiny_dataset, "image_wise", part).iter_batches(batch_size=None))
        got = {k: np.concatenate([b[k] for b in batches]) for k in batches[0]}
        order = np.argsort(got["index"])  # Ray Data keeps no block order by default
        want = expected.gather(np.arange(len(expected)))
        assert sorted(got) == sorted(want) and len(got["index"]) == len(expected) > 0
        for key, value in want.items():
            assert got[key][order].dtype == value.dtype and np.array_equal(got[key][order], value), (part, key)


def test_labels_are_compared_at_the_stored_precision_as_training_and_the_statistics_do(tmp_path):
    """ε stored as float16 and equal to float16(δ): in float32 it is above δ (0.0020008 > 0.002), at its stored
    precision it is δ itself, so negative. The reader, training's labels and the statistics agree on every row."""
    from factory.datasets.statistics import positive_labels
    from factory.training.data import labels_of

    root = tmp_path / "ds"
    arrays = write_synthetic(root, n=300, chunk=100, threshold=0.002, quality_dtype=np.float16)
    eps = arrays["robust_ferrari_canny"]
    at_delta = eps == np.float16(0.002)
    assert at_delta.any() and (eps[at_delta].astype(np.float32) > np.float32(0.002)).all()  # the hostile rows
    expected = labels_of(open_dataset(root), 0.002)
    np.testing.assert_array_equal(expected, positive_labels(eps, 0.002).astype(np.int64))
    assert not expected[at_delta].any()
    for part in ("train", "val"):
        ds = GraspDataset(root, "image_wise", part)
        batch = ds.batch(np.arange(len(ds)))
        np.testing.assert_array_equal(batch["label"].numpy(), expected[ds.indices])
        np.testing.assert_array_equal(batch["quality"].numpy(), eps[ds.indices].astype(np.float32))
