"""Output store and shard storage: round trips, atomic commits, corruption detection, unusable outputs."""

from __future__ import annotations

import errno
import json
import os
import uuid
from pathlib import Path

import fsspec
import h5py
import numpy as np
import pytest
import zarr

from factory.core.errors import CorruptDataError
from factory.core.hashing import array_digest
from factory.core.layout import shard_path
from factory.core.spec import StorageSpec
from factory.core.storage import OutputError, OutputStore
from factory.generation import shards
from factory.generation.shards import (
    ArrayInfo,
    clean_temporaries,
    read_shard,
    read_shard_attrs,
    verify_shard,
    write_shard,
)

FORMATS = ["zarr", "hdf5"]
ATTRS = {"object_id": "box-0007", "pose_index": 3, "pose_probability": 0.25, "camera": {"focal_px": [520.0, 530.0]}}


def make_shard(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Datapoints shaped like Dex-Net's: smooth depth patches, 0/255 masks, 7-vector poses, labels, qualities."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:32, 0:32].astype(np.float32) / 32.0
    tilt = rng.uniform(-0.01, 0.01, size=(n, 2, 1, 1)).astype(np.float32)
    depth = 0.7 + tilt[:, 0] * xx + tilt[:, 1] * yy + rng.normal(0, 1e-4, size=(n, 32, 32)).astype(np.float32)
    return {
        "depth": depth[..., None].astype(np.float32),
        "mask": np.where(depth[..., None] < 0.7, 255, 0).astype(np.uint8),
        "pose": rng.normal(size=(n, 7)).astype(np.float32),
        "label": rng.integers(0, 2, size=n).astype(np.uint32),
        "quality": rng.uniform(0, 0.01, size=n).astype(np.float32),
    }


def spec(fmt: str, **kw) -> StorageSpec:
    return StorageSpec(format=fmt, **kw)


@pytest.fixture
def out(tmp_path: Path) -> OutputStore:
    return OutputStore(str(tmp_path / "job"))


@pytest.fixture
def memory_url():
    url = f"memory://test-{uuid.uuid4().hex}"
    yield url
    fs, root = fsspec.core.url_to_fs(url)
    if fs.exists(root):
        fs.rm(root, recursive=True)


def assert_identical(got: dict[str, np.ndarray], want: dict[str, np.ndarray]) -> None:
    assert sorted(got) == sorted(want)
    for name, a in want.items():
        assert got[name].dtype == a.dtype and got[name].shape == a.shape, name
        assert got[name].tobytes() == a.tobytes(), name


def committed(store: OutputStore) -> list[str]:
    """Everything under shards/ other than the (empty) temporaries directory."""
    return [n for n in store.list_dir("shards") if n != ".tmp"] + store.list_dir("shards/.tmp")


# -- round trips ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("fmt", FORMATS)
def test_realistic_shard_round_trips_byte_identical(out: OutputStore, fmt: str) -> None:
    arrays = make_shard(2500)
    infos = write_shard(out, "obj-0007.pose-03", arrays, spec(fmt, datapoints_per_chunk=1000), ATTRS).arrays

    assert_identical(read_shard(out, "obj-0007.pose-03", fmt), arrays)
    assert read_shard_attrs(out, "obj-0007.pose-03", fmt) == ATTRS
    for name, a in arrays.items():
        assert infos[name] == ArrayInfo(a.shape, a.dtype.str, array_digest(a), a.nbytes)
    assert verify_shard(out, "obj-0007.pose-03", fmt, infos) == []
    assert out.list_dir("shards") == [".tmp", shard_path("obj-0007.pose-03", fmt).split("/")[1]]
    assert out.list_dir("shards/.tmp") == []


def test_zarr_chunks_follow_the_spec(out: OutputStore) -> None:
    write_shard(out, "s", make_shard(2500), spec("zarr", datapoints_per_chunk=1000), {})
    group = zarr.open_group(out.local_path("shards/s.zarr"), mode="r")
    assert group["depth"].chunks == (1000, 32, 32, 1)
    assert group["label"].chunks == (1000,)


@pytest.mark.parametrize("fmt", FORMATS)
def test_empty_shard(out: OutputStore, fmt: str) -> None:
    arrays = make_shard(0)
    infos = write_shard(out, "empty", arrays, spec(fmt), {"n": 0}).arrays
    assert_identical(read_shard(out, "empty", fmt), arrays)
    assert read_shard_attrs(out, "empty", fmt) == {"n": 0}
    assert verify_shard(out, "empty", fmt, infos) == []


@pytest.mark.parametrize("fmt", FORMATS)
def test_memory_url_round_trips(memory_url: str, fmt: str) -> None:
    store = OutputStore(memory_url)
    assert not store.is_local
    arrays = make_shard(300)
    infos = write_shard(store, "remote", arrays, spec(fmt, datapoints_per_chunk=100), ATTRS).arrays
    assert_identical(read_shard(store, "remote", fmt), arrays)
    assert read_shard_attrs(store, "remote", fmt) == ATTRS
    assert verify_shard(store, "remote", fmt, infos) == []
    assert store.nbytes(shard_path("remote", fmt)) > 0


def test_compression_applies(tmp_path: Path) -> None:
    arrays = make_shard(1000)
    sizes = {}
    for fmt, codec in [("zarr", "zstd"), ("zarr", "gzip"), ("zarr", "none"), ("hdf5", "lzf"), ("hdf5", "none")]:
        store = OutputStore(str(tmp_path / f"{fmt}-{codec}"))
        write_shard(store, "s", arrays, spec(fmt, compression=codec), {})
        sizes[fmt, codec] = store.nbytes(shard_path("s", fmt))
    raw = sum(a.nbytes for a in arrays.values())
    assert sizes["zarr", "none"] >= raw
    assert sizes["zarr", "zstd"] < 0.8 * sizes["zarr", "none"]
    assert sizes["zarr", "gzip"] < 0.8 * sizes["zarr", "none"]
    assert sizes["hdf5", "lzf"] < 0.9 * sizes["hdf5", "none"]


def test_default_codec_is_used(out: OutputStore) -> None:
    write_shard(out, "z", make_shard(10), spec("zarr"), {})
    codecs = zarr.open_group(out.local_path("shards/z.zarr"), mode="r")["depth"].compressors
    assert [type(c).__name__ for c in codecs] == ["ZstdCodec"]
    write_shard(out, "h", make_shard(10), spec("hdf5"), {})
    with h5py.File(out.local_path("shards/h.h5"), "r") as f:
        assert f["depth"].compression == "lzf"


# -- atomic commits -------------------------------------------------------------------------------------------


def _fail_after_first(monkeypatch: pytest.MonkeyPatch, cls: type, method: str) -> None:
    """Make ``cls.method`` work once, then raise ENOSPC, as a disk filling up mid-shard would."""
    original = getattr(cls, method)
    calls = []

    def flaky(self, *args, **kwargs):
        calls.append(1)
        if len(calls) > 1:
            raise OSError(errno.ENOSPC, "No space left on device")
        return original(self, *args, **kwargs)

    monkeypatch.setattr(cls, method, flaky)


@pytest.mark.parametrize(
    ("fmt", "cls", "method"), [("zarr", zarr.Group, "create_array"), ("hdf5", h5py.Group, "create_dataset")]
)
def test_failed_write_commits_nothing(monkeypatch, out: OutputStore, fmt: str, cls: type, method: str) -> None:
    _fail_after_first(monkeypatch, cls, method)
    with pytest.raises(OutputError, match="No space left on device") as info:
        write_shard(out, "s", make_shard(50), spec(fmt), {})
    assert shard_path("s", fmt) in str(info.value)
    assert not out.exists(shard_path("s", fmt))
    assert committed(out) == []


def test_failed_remote_write_leaves_nothing(monkeypatch, memory_url: str) -> None:
    store = OutputStore(memory_url)
    _fail_after_first(monkeypatch, zarr.Group, "create_array")
    with pytest.raises(OutputError):
        write_shard(store, "s", make_shard(50), spec("zarr"), {})
    assert store.list_dir("shards") == []


@pytest.mark.parametrize(
    ("damage", "reported"),
    [
        (lambda path: os.remove(path), "array 'pose' chunk pose/c/0/0 missing"),
        (
            lambda path: Path(path).write_bytes(Path(path).read_bytes()[:-1] + b"\0"),
            "array 'pose' chunk pose/c/0/0 differs",
        ),
        (lambda path: Path(path + "x").write_bytes(b"1"), "array 'pose' has an unexpected chunk pose/c/0/0x"),
    ],
)
def test_failed_read_back_commits_nothing(monkeypatch, out: OutputStore, damage, reported: str) -> None:
    original = shards._write_zarr

    def lossy_write(store, rel, *args):
        # Storage that acknowledges a write and then loses, alters or adds a chunk.
        written = original(store, rel, *args)
        damage(os.path.join(store.local_path(rel), "pose", "c", "0", "0"))
        return written

    monkeypatch.setattr(shards, "_write_zarr", lossy_write)
    with pytest.raises(OutputError, match=f"read-back verification failed.*{reported}"):
        write_shard(out, "s", make_shard(20), spec("zarr"), {})
    assert committed(out) == []


@pytest.mark.parametrize("codec", ["zstd", "gzip", "none"])
def test_local_zarr_chunks_are_the_files_zarr_writes(tmp_path: Path, codec: str) -> None:
    # 2,500 rows in chunks of 1,000: a padded edge chunk; an all-zero middle chunk of "label", which zarr leaves out.
    arrays = make_shard(2500)
    arrays["label"][1000:2000] = 0
    arrays["flag"] = np.zeros(2500, dtype=bool)  # no chunk at all
    arrays["empty"] = np.zeros((2500, 0), dtype=np.float32)
    storage = spec("zarr", compression=codec, datapoints_per_chunk=1000)
    ours = OutputStore(str(tmp_path / "ours"))
    write_shard(ours, "s", arrays, storage, ATTRS)
    # zarr-python writing the same arrays with the same metadata, through a store it does not know is local
    group = zarr.open_group(str(tmp_path / "zarr.zarr"), mode="w", attributes=ATTRS)
    level = storage.compression_level
    codecs = {"zstd": zarr.codecs.ZstdCodec(level=level), "gzip": zarr.codecs.GzipCodec(level=level), "none": None}
    for name, a in sorted(arrays.items()):
        z = group.create_array(
            name,
            shape=a.shape,
            dtype=a.dtype,
            chunks=(1000, *(max(1, d) for d in a.shape[1:])),
            compressors=codecs[codec],
            fill_value=0,
        )
        z[...] = a

    def files(root: Path) -> dict[str, bytes]:
        out = {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}
        if codec == "gzip":  # a gzip member's bytes 4-7 are its writing time (numcodecs' GZip, in zarr too)
            out = {k: v if k.endswith("zarr.json") else v[:4] + v[8:] for k, v in out.items()}
        return out

    theirs = files(tmp_path / "zarr.zarr")
    assert "label/c/1" not in theirs and not any(k.startswith("flag/c") for k in theirs)
    assert files(Path(ours.local_path(shard_path("s", "zarr")))) == theirs


@pytest.mark.parametrize("fmt", FORMATS)
def test_stale_target_is_replaced(out: OutputStore, fmt: str) -> None:
    target = Path(out.local_path(shard_path("s", fmt)))
    if fmt == "zarr":
        (target / "depth").mkdir(parents=True)
        (target / "depth" / "junk").write_bytes(b"half of an old attempt")
    else:
        target.parent.mkdir(parents=True)
        target.write_bytes(b"not an hdf5 file")
    arrays = make_shard(40)
    infos = write_shard(out, "s", arrays, spec(fmt), {}).arrays
    assert verify_shard(out, "s", fmt, infos) == []
    assert_identical(read_shard(out, "s", fmt), arrays)
    assert not (target / "depth" / "junk").exists()


def test_invalid_inputs_are_refused_before_writing(out: OutputStore) -> None:
    arrays = make_shard(5)
    with pytest.raises(ValueError, match="first dimension"):
        write_shard(out, "s", {**arrays, "label": np.zeros(4, np.uint32)}, spec("zarr"), {})
    with pytest.raises(ValueError, match="JSON"):
        write_shard(out, "s", arrays, spec("zarr"), {"q": float("nan")})
    with pytest.raises(ValueError, match="dtype"):
        write_shard(out, "s", {"names": np.array(["a", "b"], dtype=object)}, spec("zarr"), {})
    with pytest.raises(ValueError, match="invalid shard id"):
        write_shard(out, "../s", arrays, spec("zarr"), {})
    assert not out.exists("shards")


def test_clean_temporaries_removes_leftovers(out: OutputStore) -> None:
    leftover = Path(out.local_path("shards/.tmp/s.0123abcd.zarr/depth"))
    leftover.mkdir(parents=True)
    (leftover / "zarr.json").write_text("{}")
    assert clean_temporaries(out) == 1
    assert out.list_dir("shards/.tmp") == []
    assert clean_temporaries(out) == 0


# -- verification ---------------------------------------------------------------------------------------------


@pytest.fixture
def zarr_shard(out: OutputStore) -> tuple[OutputStore, dict[str, ArrayInfo], Path]:
    infos = write_shard(out, "s", make_shard(300), spec("zarr", datapoints_per_chunk=100), {}).arrays
    return out, infos, Path(out.local_path("shards/s.zarr"))


@pytest.mark.parametrize(
    "damage",
    [
        lambda p: p.write_bytes(p.read_bytes()[:100] + bytes([p.read_bytes()[100] ^ 0xFF]) + p.read_bytes()[101:]),
        lambda p: p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2]),
        lambda p: p.unlink(),
    ],
    ids=["flipped-byte", "truncated", "deleted"],
)
def test_verify_catches_damaged_zarr_chunk(zarr_shard, damage) -> None:
    store, infos, root = zarr_shard
    damage(root / "depth" / "c" / "1" / "0" / "0" / "0")
    problems = verify_shard(store, "s", "zarr", infos)
    assert len(problems) == 1 and "'depth'" in problems[0] and "shards/s.zarr" in problems[0]


def test_verify_reports_deleted_chunk_as_checksum_mismatch(zarr_shard) -> None:
    # Zarr reads a missing chunk as fill value, so only the checksum can notice.
    store, infos, root = zarr_shard
    (root / "pose" / "c" / "2" / "0").unlink()
    assert read_shard(store, "s", "zarr")["pose"][200:].max() == 0
    [problem] = verify_shard(store, "s", "zarr", infos)
    assert "'pose' checksum mismatch" in problem


def test_verify_catches_missing_and_unexpected_arrays(zarr_shard) -> None:
    store, infos, root = zarr_shard
    store.remove("shards/s.zarr/label")
    assert verify_shard(store, "s", "zarr", infos) == [f"{root}: array 'label' missing"]
    fewer = {k: v for k, v in infos.items() if k not in ("label", "mask")}
    assert verify_shard(store, "s", "zarr", fewer) == [f"{root}: unexpected array 'mask'"]


@pytest.mark.parametrize(
    ("field", "value", "reported"),
    [("dtype", "<i8", "expected <i8 (300,)"), ("shape", (301,), "expected <u4 (301,)")],
)
def test_verify_catches_dtype_and_shape_mismatch(zarr_shard, field, value, reported) -> None:
    store, infos, _ = zarr_shard
    label = infos["label"]
    wrong = ArrayInfo(**{**label.__dict__, field: value})
    [problem] = verify_shard(store, "s", "zarr", {**infos, "label": wrong})
    assert "array 'label' is <u4 (300,)" in problem and reported in problem


def test_verify_reports_missing_shard(out: OutputStore) -> None:
    assert verify_shard(out, "nope", "hdf5", {}) == [f"{out.local_path('shards/nope.h5')}: shard missing"]


@pytest.mark.parametrize("cut", ["truncated", "corrupt"])
def test_verify_catches_damaged_hdf5(out: OutputStore, cut: str) -> None:
    infos = write_shard(out, "s", make_shard(300), spec("hdf5", datapoints_per_chunk=100), {}).arrays
    path = Path(out.local_path("shards/s.h5"))
    data = bytearray(path.read_bytes())
    if cut == "truncated":
        data = data[: len(data) // 2]
    else:
        data[len(data) // 2 : len(data) // 2 + 64] = bytes(64)  # wipe bytes inside the array data
    path.write_bytes(bytes(data))
    problems = verify_shard(out, "s", "hdf5", infos)
    assert problems and all(str(path) in p for p in problems)
    if cut == "truncated":
        assert "unreadable" in problems[0]


# -- array records --------------------------------------------------------------------------------------------


def test_array_info_json_round_trip() -> None:
    info = ArrayInfo.of(np.zeros((3, 7), np.float32))
    assert info.shape == (3, 7) and info.dtype == "<f4" and info.nbytes == 84
    assert ArrayInfo.from_json(json.loads(json.dumps(info.to_json()))) == info
    with pytest.raises(ValueError, match="sha256"):
        ArrayInfo.from_json({"shape": [3], "dtype": "<f4", "nbytes": 12})


# -- output store ---------------------------------------------------------------------------------------------


def test_write_bytes_atomic_leaves_no_partial_file(monkeypatch, out: OutputStore) -> None:
    out.write_bytes_atomic("manifests/a.json", b"old")

    def broken_fsync(fd: int) -> None:
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(os, "fsync", broken_fsync)
    with pytest.raises(OutputError, match="Input/output error") as info:
        out.write_bytes_atomic("manifests/a.json", b"new")
    assert out.local_path("manifests/a.json") in str(info.value)
    assert out.list_dir("manifests") == ["a.json"]
    assert out.read_bytes("manifests/a.json") == b"old"


def test_json_is_written_canonically(out: OutputStore) -> None:
    out.write_json_atomic("m.json", {"b": 1, "a": [1, 2]})
    assert out.read_bytes("m.json").decode() == '{\n  "a": [\n    1,\n    2\n  ],\n  "b": 1\n}\n'
    with pytest.raises(ValueError):
        out.write_json_atomic("m.json", {"x": float("inf")})


def test_store_files_and_trees(out: OutputStore) -> None:
    assert out.list_dir("shards") == [] and not out.exists("a")
    out.write_bytes_atomic("a/b/one", b"12345")
    out.write_bytes_atomic("a/two", b"678")
    assert out.list_dir("a") == ["b", "two"]
    assert out.nbytes("a/b/one") == 5 and out.nbytes("a") == 8
    out.remove("a/b")
    out.remove("a/b")  # already gone: no error
    assert out.list_dir("a") == ["two"]
    with pytest.raises(ValueError, match="not a relative path"):
        out.exists("../escape")
    with pytest.raises(FileNotFoundError):
        out.nbytes("missing")


def test_memory_store_files(memory_url: str) -> None:
    store = OutputStore(memory_url)
    store.check_writable()
    store.write_json_atomic("manifests/x.json", {"k": 1})
    assert json.loads(store.read_bytes("manifests/x.json")) == {"k": 1}
    assert store.list_dir("manifests") == ["x.json"] and store.list_dir("nothing") == []
    assert store.url("manifests/x.json") == f"{memory_url}/manifests/x.json"
    store.remove("manifests")
    assert not store.exists("manifests/x.json")


def test_check_writable_creates_root_and_leaves_nothing(tmp_path: Path) -> None:
    store = OutputStore(str(tmp_path / "new" / "job"))
    store.check_writable()
    assert store.list_dir("") == []


def test_check_writable_under_a_regular_file(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    store = OutputStore(str(tmp_path / "file" / "job"))
    with pytest.raises(OutputError, match="not writable") as info:
        store.check_writable()
    assert str(tmp_path / "file" / "job") in str(info.value)


@pytest.mark.parametrize(
    ("target", "error", "reason"),
    [
        ("open", PermissionError(errno.EACCES, "Permission denied"), "Permission denied"),
        ("write", OSError(errno.ENOSPC, "No space left on device"), "No space left on device"),
    ],
)
def test_check_writable_names_the_os_reason(monkeypatch, tmp_path: Path, target: str, error: OSError, reason: str):
    def fail(*args, **kwargs):
        raise error

    monkeypatch.setattr(os, target, fail)
    store = OutputStore(str(tmp_path / "job"))
    with pytest.raises(OutputError) as info:
        store.check_writable()
    assert str(info.value) == f"output {tmp_path / 'job'}: not writable: {reason}"


def test_unknown_protocol_is_an_output_error() -> None:
    with pytest.raises(OutputError, match="nosuchproto://bucket/job"):
        OutputStore("nosuchproto://bucket/job")


def test_fast_local_zarr_read_equals_zarr_and_fails_loudly_on_damage(tmp_path) -> None:
    """read_shard reads local Zarr shards from their chunk files; it must agree with zarr exactly."""
    import zarr as zarr_module

    from factory.core.layout import shard_path
    from factory.core.spec import StorageSpec
    from factory.core.storage import OutputStore
    from factory.generation.shards import read_shard, write_shard

    rng = np.random.default_rng(0)
    arrays = {
        "depth": rng.random((2500, 32, 32, 1)).astype(np.float32),
        "mask": (rng.random((2500, 32, 32, 1)) > 0.5).astype(np.uint8) * 255,
        "poses": rng.random((2500, 7)).astype(np.float32),
        "ids": np.arange(2500, dtype=np.uint32),
        "zeros": np.zeros(2500, dtype=np.float32),  # all-fill chunks are not stored at all
    }
    for codec in ("zstd", "gzip", "none"):
        store = OutputStore(str(tmp_path / codec))
        write_shard(store, "s1", arrays, StorageSpec(compression=codec), {})
        fast = read_shard(store, "s1", "zarr")
        group = zarr_module.open_group(store.local_path(shard_path("s1", "zarr")), mode="r")
        for name, a in arrays.items():
            assert fast[name].dtype == a.dtype and fast[name].tobytes() == a.tobytes(), (codec, name)
            assert np.asarray(group[name][...]).tobytes() == a.tobytes()
    chunk = tmp_path / "zstd" / "shards" / "s1.zarr" / "depth" / "c" / "1" / "0" / "0" / "0"
    chunk.write_bytes(chunk.read_bytes()[:100])
    # Whatever the decoder raises, a reader gets one error naming the shard (issue 11: CorruptDataError).
    with pytest.raises(CorruptDataError, match=r"s1\.zarr: unreadable \(\w+"):
        read_shard(OutputStore(str(tmp_path / "zstd")), "s1", "zarr")
