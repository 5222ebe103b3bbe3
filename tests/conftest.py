"""Shared test fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from factory.core import numerics

REPO = Path(__file__).resolve().parent.parent

# Before numpy is imported: the tests compute (in this process and in Ray's workers) with the numerics every
# x86-64 CPU shares, so the values they pin hold on any of them.
if not numerics.apply():
    raise pytest.UsageError(
        "numpy was imported before tests/conftest.py could pin its dispatch (factory.core.numerics)"
    )

# pyrender's OpenGL platform is fixed at import: the tests render on the CPU with OSMesa.
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")


# Slower than about 5 s each on a 2-core machine (pytest --durations), besides what builds the session fixtures.
SLOW = {
    "test_two_workers_train_into_one_run_folder",
    "test_resumed_run_ends_with_the_same_weights",
    "test_two_node_cluster_runs_a_job_through_address",
    "test_driver_killed_then_resume_runs_only_the_missing_shards",
    "test_cli_train_and_evaluate",
    "test_ctrl_c_stops_cleanly_and_resume_completes",
    "test_merge_then_train",
    "test_trains_on_an_imported_gqcnn_folder_and_evaluates_across_datasets",
    "test_initialisation_is_truncated_he_and_seeded",
    "test_resume_refuses_another_spec_or_dataset",
    "test_train_batches_do_not_depend_on_workers_and_resume_mid_epoch",
}

# Module fixtures that train a network (tens of seconds each): their tests are kept on one xdist worker.
SHARED_FIXTURES = ("trained", "runs")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark what needs Ray (every test that uses the session's Ray, directly or through a job fixture; modules that
    start their own mark themselves) and what is slow, so that ``-m "not ray and not slow"`` is a quick loop.

    Under pytest-xdist (``-n 2``, the default: most of the suite waits on processes starting, so two share the two
    cores), the tests of the session's Ray are one group, run one after another by one worker (one session Ray and
    one job fixture for them all); the Ray tests that start their own nodes are another, so that no two clusters
    are started at once; the tests sharing one costly module fixture (:data:`SHARED_FIXTURES`) a group each, built
    once; the rest is spread over both workers."""
    for item in items:
        names = getattr(item, "fixturenames", ())
        if "ray_session" in names:
            item.add_marker(pytest.mark.ray)
        if item.originalname in SLOW:
            item.add_marker(pytest.mark.slow)
        if item.get_closest_marker("ray") is not None:
            item.add_marker(pytest.mark.xdist_group("ray" if "ray_session" in names else "ray-nodes"))
        else:
            shared = [name for name in SHARED_FIXTURES if name in names]
            if shared:
                item.add_marker(pytest.mark.xdist_group(f"{item.path.name}:{shared[0]}"))


@pytest.fixture
def jobs_dir() -> Path:
    return REPO / "jobs"


@pytest.fixture(scope="session")
def ray_session():
    """One local Ray for the whole test session (2 CPUs, as on CI), started as the factory starts one: on loopback,
    token authentication on."""
    from factory.core.ray_connect import connect_ray

    ray, _ = connect_ray(None, 2)
    yield ray
    ray.shutdown()


TINY_JOB = {
    "name": "tiny",
    "seed": 5,
    "objects": {"source": "procedural", "count": 3, "families": ["can", "bottle", "mug"]},
    "stable_poses": {"max_per_object": 2},
    "grasps": {"target_num_grasps": 30, "num_candidates": 200},
    "camera": {"images_per_stable_pose": 4},
}


@pytest.fixture(scope="session")
def tiny_job(ray_session, tmp_path_factory) -> Path:
    """A small finished job output (3 objects, ~6 shards, a few hundred datapoints)."""
    from factory.core.spec import parse_spec
    from factory.generation.scheduler import run_job

    out = tmp_path_factory.mktemp("tiny-job")
    result = run_job(parse_spec(TINY_JOB), str(out), progress=False)
    assert result.ok and result.datapoints > 100
    return out


@pytest.fixture(scope="session")
def tiny_dataset(tiny_job, tmp_path_factory) -> Path:
    """``tiny_job`` merged into a Zarr dataset folder, in the default (shard) layout, its files hard links to the
    job's (treat as read-only; copy before damaging it: shutil.copytree makes real copies)."""
    from factory.datasets.merge import merge_job

    target = tmp_path_factory.mktemp("tiny-ds") / "ds"
    assert merge_job(str(tiny_job), target, progress=False).layout == "shards"
    return target


@pytest.fixture(scope="session")
def tiny_dataset_concatenated(tiny_job, tmp_path_factory) -> Path:
    """``tiny_job`` merged into a Zarr dataset folder with one array per field (treat as read-only)."""
    from factory.datasets.merge import merge_job

    target = tmp_path_factory.mktemp("tiny-ds-concatenated") / "ds"
    merge_job(str(tiny_job), target, progress=False, layout="concatenated")
    return target


def marked_pids(mark: str) -> list[int]:
    """Every process (but this one) whose environment carries ``FACTORY_TEST_MARK=mark``: a command started with
    it and every process it started, wherever they were reparented."""
    needle = f"FACTORY_TEST_MARK={mark}".encode()
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit() and int(entry) != os.getpid():
            try:
                if needle in Path(f"/proc/{entry}/environ").read_bytes():
                    found.append(int(entry))
            except OSError:
                continue
    return found


def kill_marked(mark: str) -> None:
    """SIGKILL every process of :func:`marked_pids`."""
    import signal

    for pid in marked_pids(mark):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            continue


def store_arrays(root: Path, arrays: dict, chunk: int) -> None:
    """A new folder ``root`` with a Zarr group of ``arrays`` in chunks of ``chunk`` rows, as a merged dataset's."""
    import zarr

    from factory.core.layout import ZARR_DATA

    root.mkdir(parents=True)
    group = zarr.open_group(str(root / ZARR_DATA), mode="w")
    for k, a in arrays.items():
        group.create_array(k, shape=a.shape, dtype=a.dtype, chunks=(chunk, *a.shape[1:]))[:] = a


def seal_dataset(root: Path, meta: dict) -> dict:
    """:func:`factory.datasets.dataset_builder.seal_dataset` for a fixture: when ``meta`` claims a merge (a source with
    a config hash and a config), the hash of its config and its version id are filled in first, as merge computes them,
    so that the hand-made record opens like a merged one."""
    from factory.core.formats import ShardRow, SplitInfo
    from factory.core.layout import DATASET_FILE
    from factory.core.spec import parse_recorded_spec
    from factory.datasets.dataset import version_id, write_json
    from factory.datasets.dataset_builder import seal_dataset as seal

    sealed = seal(root, meta)  # the split digests, which the version id hashes
    source = sealed.get("source")
    if source is None or "config_hash" not in source or sealed.get("config") is None:
        return sealed
    fmt = sealed.get("format_version", 1)
    # read as every reader of a recorded config reads it (a section it holds lacks the later fields)
    config = parse_recorded_spec(sealed["config"], "hand-made dataset")
    source["config_hash"] = config.config_hash(1 if fmt == 1 else 2)
    sealed["version_id"] = version_id(
        source["config_hash"],
        [ShardRow.model_validate(r) for r in sealed.get("shards", ())],
        {k: SplitInfo.model_validate(v) for k, v in sealed["splits"].items()},
    )
    write_json(root / DATASET_FILE, sealed)
    return sealed


def write_separable(root: Path, n: int = 1200, chunk: int = 250, seed: int = 3) -> dict:
    """A merged-dataset folder whose label is visible in the image: positives have a 3 cm deep square pit at the
    centre of a table 0.6–0.8 m away, negatives a 3 cm high square bump; both with 1 mm pixel noise. Gripper depth
    0.68–0.72 m, unrelated to the label. About 30 % positive, three splits (image-, pose- and object-wise);
    object labels in blocks of 50 rows, families 'pit' and 'bump' recorded per 50-row shard row."""
    import numpy as np

    from factory.core.layout import ZARR_DATA
    from factory.datasets.dataset import save_split

    rng = np.random.default_rng(seed)
    positive = rng.random(n) < 0.3
    table = rng.uniform(0.6, 0.8, n).astype(np.float32)[:, None, None, None]
    images = table + 0.001 * rng.standard_normal((n, 32, 32, 1)).astype(np.float32)
    images[:, 12:20, 12:20, 0] += np.where(positive, 0.03, -0.03)[:, None, None].astype(np.float32)
    poses = np.zeros((n, 7), np.float32)
    poses[:, 2] = rng.uniform(0.68, 0.72, n)
    arrays = {
        "depth_ims_tf_table": images.astype(np.float32),
        "hand_poses": poses,
        "robust_ferrari_canny": np.where(positive, 0.01, 0.0).astype(np.float32),
        "obj_labels": (np.arange(n) // 50).astype(np.uint32),
    }
    store_arrays(root, arrays, chunk)
    order = rng.permutation(n)
    cut = int(0.8 * n)
    save_split(root, "image_wise", order[:cut], order[cut:])
    objects = arrays["obj_labels"]
    in_train = objects < int(0.8 * objects.max() + 1)
    save_split(root, "object_wise", np.flatnonzero(in_train), np.flatnonzero(~in_train))
    save_split(root, "stable_pose_wise", np.flatnonzero(in_train), np.flatnonzero(~in_train))
    shards = [
        {"shard_id": f"s{i}", "object_id": f"o{i}", "family": "pit" if i % 2 else "bump", "start": s, "count": 50}
        for i, s in enumerate(range(0, n, 50))
    ]
    seal_dataset(
        root,
        {
            "num_datapoints": n,
            "storage": {"format": "zarr", "path": ZARR_DATA, "chunk": chunk},
            "fields": {k: {"dtype": a.dtype.name, "shape": list(a.shape[1:])} for k, a in arrays.items()},
            "version_id": f"separable-{n}-{seed}",
            "config": {"quality": {"label_threshold": 0.002}},
            "shards": shards,
        },
    )
    return arrays


@pytest.fixture(scope="session")
def separable_dataset(tmp_path_factory) -> Path:
    """A small dataset whose labels a GQ-CNN can learn quickly (see write_separable); read-only."""
    root = tmp_path_factory.mktemp("separable") / "ds"
    write_separable(root)
    return root
