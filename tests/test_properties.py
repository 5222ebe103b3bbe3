"""Property-based tests (hypothesis) of pure invariants: canonical hashing, grasp frames, the gqcnn layout.

Each property is derived from the documented contract or from the geometry, not from the implementation: the
digests from what they promise to cover (values, dtype, shape; not memory layout or byte order), the grasp frames
from the frame convention of ``workers.grasps.gripper`` (columns x = approach, y = jaw, z = x × y, rotated about y
by the approach angle), the gqcnn files from the layout of ``factory.datasets.gqcnn.layout``. Examples are drawn
deterministically (``derandomize``) so that CI sees the same cases on every run.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import tempfile
import warnings
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from factory.core.gripper_spec import GripperSpec
from factory.core.hashing import array_digest, canonical_json, sha256_hex
from factory.core.spec import CollisionSpec
from factory.datasets.dataset import open_dataset
from factory.datasets.gqcnn.export import export_gqcnn
from factory.datasets.gqcnn.importer import import_gqcnn
from factory.datasets.gqcnn.layout import (
    CONFIG_FILE,
    RELEASED_NAMES,
    TENSORS_DIR,
    GqcnnFormatError,
    config_shape,
    export_names,
    field_config,
    save_npz,
)
from workers.grasps.collision import GraspCollisionChecker
from workers.grasps.gripper import grasp_frames

# Deterministic and modest: the whole file runs in well under half a minute on a 2-core machine.
PROPERTY = settings(max_examples=60, deadline=None, derandomize=True)
HEAVY = settings(max_examples=12, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])

# The dtypes shards and gqcnn files may hold (kinds b, i, u, f, c), in native byte order.
DTYPES = [
    np.dtype(t)
    for t in (
        "bool",
        "int8",
        "int16",
        "int32",
        "int64",
        "uint8",
        "uint16",
        "uint32",
        "uint64",
        "float16",
        "float32",
        "float64",
        "complex64",
        "complex128",
    )
]


# -- canonical hashing ---------------------------------------------------------------------------------------------

json_scalars = (
    st.none() | st.booleans() | st.integers(-(2**63), 2**63) | st.floats(allow_nan=False, allow_infinity=False)
)
json_values = st.recursive(
    json_scalars | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=12,
)


def _reordered(value: Any, rng: np.random.Generator) -> Any:
    """``value`` with every dict rebuilt in another insertion order (equal as a value, different as built)."""
    if isinstance(value, dict):
        keys = list(value)
        return {k: _reordered(value[k], rng) for k in (keys[i] for i in rng.permutation(len(keys)))}
    if isinstance(value, list):
        return [_reordered(v, rng) for v in value]
    return value


@PROPERTY
@given(json_values, st.integers(0, 2**32 - 1))
def test_canonical_json_ignores_dict_insertion_order(value: Any, seed: int) -> None:
    other = _reordered(value, np.random.default_rng(seed))
    assert canonical_json(other) == canonical_json(value)
    assert sha256_hex(canonical_json(other)) == sha256_hex(canonical_json(value))


@PROPERTY
@given(json_values)
def test_canonical_json_is_compact_sorted_and_reads_back(value: Any) -> None:
    text = canonical_json(value)
    orders: list[list[str]] = []

    def keep_order(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        orders.append([k for k, _ in pairs])
        return dict(pairs)

    assert json.loads(text, object_pairs_hook=keep_order) == value  # equal strings mean equal values
    assert all(keys == sorted(keys) for keys in orders)  # every object's keys in code-point order
    # Compact: nothing but string literals holds a space, tab or newline.
    assert not re.search(r"\s", re.sub(r'"(?:[^"\\]|\\.)*"', "", text))
    # Written as UTF-8, not \u escapes, so a name reads as typed.
    assert all(c in text for c in _strings_in(value) if c not in '"\\' and c.isprintable())
    assert sha256_hex(text) == hashlib.sha256(text.encode("utf-8")).hexdigest() == sha256_hex(text.encode("utf-8"))


def _strings_in(value: Any) -> str:
    """Every character of every key and string in ``value``, concatenated."""
    if isinstance(value, dict):
        return "".join(k + _strings_in(v) for k, v in value.items())
    if isinstance(value, list):
        return "".join(_strings_in(v) for v in value)
    return value if isinstance(value, str) else ""


@PROPERTY
@given(json_values, st.sampled_from([math.nan, math.inf, -math.inf]), st.booleans())
def test_canonical_json_refuses_nan_and_infinity(value: Any, bad: float, in_list: bool) -> None:
    document = {"value": value, "bad": [bad] if in_list else bad}
    with pytest.raises(ValueError, match="Out of range float values are not JSON compliant"):
        canonical_json(document)


arrays = st.sampled_from(DTYPES).flatmap(
    lambda dtype: hnp.arrays(dtype, hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=5))
)


@PROPERTY
@given(arrays)
def test_array_digest_ignores_memory_layout_and_byte_order(a: np.ndarray) -> None:
    digest = array_digest(a)
    if a.ndim:  # np.asfortranarray makes a 0-d array shape (1,)
        assert array_digest(np.asfortranarray(a)) == digest
    assert array_digest(a.astype(a.dtype.newbyteorder(">"))) == digest
    assert array_digest(a.astype(a.dtype.newbyteorder("<"))) == digest
    # A strided view (every other row of a doubled array) holds the same values in a non-contiguous layout.
    if a.ndim:
        doubled = np.repeat(a, 2, axis=0)
        assert array_digest(doubled[::2]) == digest


@PROPERTY
@given(arrays, st.sampled_from(DTYPES))
def test_array_digest_depends_on_dtype(a: np.ndarray, other: np.dtype) -> None:
    assume(other != a.dtype)
    with np.errstate(all="ignore"), warnings.catch_warnings():  # casting only makes an array of another dtype
        warnings.simplefilter("ignore", np.exceptions.ComplexWarning)
        cast = a.astype(other)
    assert array_digest(cast) != array_digest(a)
    if a.size and other.itemsize == a.dtype.itemsize:
        # The same bytes under another dtype name: the digest covers the dtype, not only the bytes.
        assert array_digest(a.view(other)) != array_digest(a)


@PROPERTY
@given(arrays.filter(lambda a: a.ndim >= 1), st.integers(0, 2))
def test_array_digest_depends_on_shape(a: np.ndarray, axis: int) -> None:
    """Arrays of one or more dimensions, as the factory digests them (shard arrays (N, ...), blocks, split
    indices); 0-d arrays are the next test's."""
    reshaped = np.expand_dims(a, min(axis, a.ndim))  # the same bytes in one more dimension
    assert array_digest(reshaped) != array_digest(a)
    if a.ndim >= 2 and a.shape[0] != a.shape[1]:
        assert array_digest(a.reshape(a.shape[1], a.shape[0], *a.shape[2:])) != array_digest(a)


def test_array_digest_tells_a_scalar_from_a_one_element_vector() -> None:
    assert array_digest(np.array(3.0)) != array_digest(np.array([3.0]))


@PROPERTY
@given(arrays)
def test_array_digest_depends_on_every_value(a: np.ndarray) -> None:
    assume(a.size and a.dtype.kind != "b")
    changed = a.copy()
    flat = changed.reshape(-1)
    flat[-1] = flat[-1] + 1 if a.dtype.kind in "iuc" else (1.0 if flat[-1] != 1.0 else 2.0)
    assume(changed.tobytes() != a.tobytes())
    assert array_digest(changed) != array_digest(a)


# -- grasp frames ----------------------------------------------------------------------------------------------------


def _rot_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# Jaw axes well away from zero length; angles over a few turns.
jaw_axes = hnp.arrays(
    np.float64,
    hnp.array_shapes(min_dims=1, max_dims=1, max_side=8).map(lambda s: (s[0], 3)),
    elements=st.floats(-2.0, 2.0),
).filter(lambda a: bool(np.all(np.linalg.norm(a, axis=1) > 1e-3)))
angles = st.floats(-4 * math.pi, 4 * math.pi)


@PROPERTY
@given(jaw_axes, st.data())
def test_grasp_frames_are_right_handed_rotations_with_the_jaw_as_y(axes: np.ndarray, data: st.DataObject) -> None:
    theta = np.array(data.draw(st.lists(angles, min_size=len(axes), max_size=len(axes))))
    R = grasp_frames(axes, theta)
    assert R.shape == (len(axes), 3, 3)
    np.testing.assert_allclose(np.einsum("nji,njk->nik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    x, y, z = R[:, :, 0], R[:, :, 1], R[:, :, 2]
    np.testing.assert_allclose(y, axes / np.linalg.norm(axes, axis=1, keepdims=True), atol=1e-12)
    np.testing.assert_allclose(np.cross(x, y), z, atol=1e-12)  # (x, y, z) right-handed: z = x × y


@PROPERTY
@given(jaw_axes)
def test_unrotated_approach_is_horizontal_as_dex_net_defines_it(axes: np.ndarray) -> None:
    """θ = 0: x0 = [y1, −y0, 0] normalised (Dex-Net's ``unrotated_full_axis``), so x0 has no z component."""
    xy = np.linalg.norm(axes[:, :2], axis=1)
    assume(bool(np.all(xy > 1e-6 * np.linalg.norm(axes, axis=1))))
    x0 = grasp_frames(axes, np.zeros(len(axes)))[:, :, 0]
    expected = np.stack([axes[:, 1], -axes[:, 0], np.zeros(len(axes))], axis=1) / xy[:, None]
    np.testing.assert_allclose(x0, expected, atol=1e-9)


@PROPERTY
@given(st.floats(1e-3, 1e3), st.sampled_from([1.0, -1.0]), angles)
def test_a_vertical_jaw_takes_x0_along_x(length: float, sign: float, theta: float) -> None:
    R = grasp_frames(np.array([[0.0, 0.0, sign * length]]), np.array([0.0]))[0]
    np.testing.assert_allclose(R[:, 0], [1.0, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(R[:, 1], [0.0, 0.0, sign], atol=1e-15)


@PROPERTY
@given(jaw_axes, angles, angles)
def test_approach_angles_compose_as_rotations_about_the_jaw(axes: np.ndarray, a: float, b: float) -> None:
    """R(a + b) = R(a) · Ry(b): the approach angle turns the frame about its own y axis, right-hand rule."""
    n = len(axes)
    first = grasp_frames(axes, np.full(n, a))
    np.testing.assert_allclose(grasp_frames(axes, np.full(n, a + b)), first @ _rot_y(b), atol=1e-9)
    np.testing.assert_allclose(grasp_frames(axes, np.full(n, a + 2 * math.pi)), first, atol=1e-9)


@PROPERTY
@given(jaw_axes, angles, st.floats(1e-3, 1e3))
def test_grasp_frames_ignore_the_jaw_axis_length(axes: np.ndarray, theta: float, scale: float) -> None:
    n = len(axes)
    np.testing.assert_allclose(
        grasp_frames(scale * axes, np.full(n, theta)), grasp_frames(axes, np.full(n, theta)), atol=1e-12
    )


@PROPERTY
@given(jaw_axes, angles, st.floats(-math.pi, math.pi))
def test_grasp_frames_turn_with_a_rotation_about_z(axes: np.ndarray, theta: float, phi: float) -> None:
    """x0 = y × ẑ, so turning the jaw axis about z turns the whole frame with it (and only about z)."""
    assume(bool(np.all(np.linalg.norm(axes[:, :2], axis=1) > 1e-3)))
    n, Rz = len(axes), _rot_z(phi)
    turned = grasp_frames(axes @ Rz.T, np.full(n, theta))
    np.testing.assert_allclose(turned, Rz @ grasp_frames(axes, np.full(n, theta)), atol=1e-9)


@PROPERTY
@given(jaw_axes, angles)
def test_swapping_the_jaws_mirrors_the_approach_angle(axes: np.ndarray, theta: float) -> None:
    """R(−y, θ) = R(y, −θ) · diag(−1, −1, 1): the same gripper turned half a turn about its z axis."""
    assume(bool(np.all(np.linalg.norm(axes[:, :2], axis=1) > 1e-3)))
    n = len(axes)
    np.testing.assert_allclose(
        grasp_frames(-axes, np.full(n, theta)),
        grasp_frames(axes, np.full(n, -theta)) @ np.diag([-1.0, -1.0, 1.0]),
        atol=1e-9,
    )


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


BOX = trimesh.creation.box(extents=(0.04, 0.05, 0.06))
COLLISION = CollisionSpec()
CHECKER = GraspCollisionChecker(BOX, GripperSpec(), COLLISION)
SAMPLES = 2 * np.pi * np.arange(COLLISION.approach_angle_samples) / COLLISION.approach_angle_samples


@PROPERTY
@given(jaw_axes, st.integers(0, 2**32 - 1), st.floats(-math.pi, math.pi))
def test_alignment_picks_the_sampled_approach_pointing_most_into_the_table(
    axes: np.ndarray, seed: int, yaw: float
) -> None:
    R = _random_rotation(np.random.default_rng(seed))
    T = np.eye(4)
    T[:3, :3] = R
    normal = R[2]  # the table's +z in object coordinates
    chosen, aligned, psi = CHECKER.align(T, axes)
    # Brute force over every sampled angle: the approach x(θ) · −n, (n, k).
    down = np.stack([grasp_frames(axes, np.full(len(axes), t))[:, :, 0] @ -normal for t in SAMPLES], axis=1)
    picked = grasp_frames(axes, chosen)[:, :, 0] @ -normal
    assert np.all(np.isin(chosen, SAMPLES))
    np.testing.assert_allclose(picked, down.max(axis=1), atol=1e-12)
    assert np.all(picked >= -1e-12)  # samples θ and θ + π give opposite values, so the best is never upward
    np.testing.assert_allclose(psi, np.arccos(np.clip(picked, 0.0, 1.0)), atol=1e-9)
    assert np.all((psi >= 0) & (psi <= math.pi / 2))
    np.testing.assert_array_equal(aligned, psi < math.radians(COLLISION.max_approach_table_angle_deg))
    # Turning the stable pose about the table normal, or moving it, leaves the normal in object coordinates as is.
    moved = T.copy()
    moved[:3, :3] = _rot_z(yaw) @ R
    moved[:3, 3] = [0.3, -0.2, 0.01]
    for got, want in zip(CHECKER.align(moved, axes), (chosen, aligned, psi), strict=True):
        np.testing.assert_array_equal(got, want)


@HEAVY
@given(st.integers(1, 4), st.integers(0, 2**32 - 1))
def test_table_grasp_poses_place_the_jaw_and_point_the_approach_down(n: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    R = _random_rotation(rng)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, rng.uniform(-0.1, 0.1, 3)
    centers = rng.uniform(-0.02, 0.02, (n, 3))
    axes = rng.standard_normal((n, 3))
    result = CHECKER.check(T, centers, axes)
    pose = result.T_table_grasp
    np.testing.assert_allclose(pose[:, 3], np.broadcast_to([0.0, 0.0, 0.0, 1.0], (n, 4)), atol=0)
    rot = pose[:, :3, :3]
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)
    np.testing.assert_allclose(pose[:, :3, 3], centers @ R.T + T[:3, 3], atol=1e-12)  # the centre, in the table
    np.testing.assert_allclose(rot[:, :, 1], (axes / np.linalg.norm(axes, axis=1, keepdims=True)) @ R.T, atol=1e-12)
    # The approach x in the table frame points down at ψ from the table normal: x · ẑ = −cos ψ.
    np.testing.assert_allclose(rot[:, 2, 0], -np.cos(result.psi), atol=1e-9)


# -- the gqcnn layout ------------------------------------------------------------------------------------------------

per_datapoint_shapes = hnp.array_shapes(min_dims=0, max_dims=3, min_side=1, max_side=64)


@PROPERTY
@given(st.sampled_from(DTYPES), per_datapoint_shapes)
def test_field_declarations_read_back_as_written(dtype: np.dtype, shape: tuple[int, ...]) -> None:
    entry = field_config("f", dtype.name, shape)
    assert list(entry) == ["dtype", "height", "width", "channels"][: 1 + len(shape)]
    assert json.loads(json.dumps(entry)) == entry  # what config.json holds
    assert config_shape("f", entry, Path("config.json")) == (dtype, shape)


@PROPERTY
@given(st.sampled_from(DTYPES), hnp.array_shapes(min_dims=4, max_dims=6, max_side=3))
def test_fields_of_more_than_three_dims_are_refused(dtype: np.dtype, shape: tuple[int, ...]) -> None:
    with pytest.raises(
        GqcnnFormatError,
        match=rf"field 'f' has per-datapoint shape {re.escape(str(shape))}: gqcnn allows at most 3 dims",
    ):
        field_config("f", dtype.name, shape)


@PROPERTY
@given(
    st.sampled_from(DTYPES).flatmap(lambda d: hnp.arrays(d, hnp.array_shapes(min_dims=1, max_dims=4, max_side=6))),
    st.sampled_from(["<", ">"]),
    st.booleans(),
)
def test_tensor_files_hold_the_array_under_arr_0(a: np.ndarray, order: Literal["<", ">"], fortran: bool) -> None:
    a = a.astype(a.dtype.newbyteorder(order))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "f_00000.npz"
        save_npz(path, np.asfortranarray(a) if fortran else a)
        with np.load(path, allow_pickle=False) as z:
            assert z.files == ["arr_0"]
            back = z["arr_0"]
    assert back.dtype == a.dtype and back.shape == a.shape
    assert array_digest(back) == array_digest(a)


field_names = st.sampled_from([*RELEASED_NAMES, *RELEASED_NAMES.values(), "hand_poses", "a", "b_2", "_c"])


# The field names a dataset can hold: a released name (binary_ims_tf) only beside ours (obj_masks), since import
# renames it to ours otherwise, and merge writes ours.
dataset_field_names = st.sets(field_names, min_size=1, max_size=6).filter(
    lambda names: all(ours in names for theirs, ours in RELEASED_NAMES.items() if theirs in names)
)


@PROPERTY
@given(dataset_field_names)
def test_import_renames_back_what_export_renamed(names: set[str]) -> None:
    """Export writes the released name where ours differs, unless both are there; import maps a released name to
    ours unless the source also has ours (module docstring of factory.datasets.gqcnn.importer). Together: the same
    names."""
    exported = export_names(sorted(names))
    assert set(exported) == names and len(set(exported.values())) == len(names)
    written = set(exported.values())
    back = {n: RELEASED_NAMES[n] if n in RELEASED_NAMES and RELEASED_NAMES[n] not in written else n for n in written}
    assert set(back.values()) == names


def _write_layout(root: Path, fields: dict[str, np.ndarray], per_file: int) -> None:
    """A gqcnn tensor layout (config.json and tensors/<field>_<NNNNN>.npz) built from the layout helpers."""
    (root / TENSORS_DIR).mkdir(parents=True)
    n = len(next(iter(fields.values())))
    config = {name: field_config(name, a.dtype.name, a.shape[1:]) for name, a in fields.items()}
    (root / CONFIG_FILE).write_text(json.dumps({"datapoints_per_file": per_file, "fields": config}))
    for name, a in fields.items():
        for i, start in enumerate(range(0, n, per_file)):
            save_npz(root / TENSORS_DIR / f"{name}_{i:05d}.npz", a[start : start + per_file])


@st.composite
def gqcnn_sources(draw: st.DrawFn) -> tuple[dict[str, np.ndarray], int]:
    """1–3 fields of n datapoints, each of its own dtype and per-datapoint shape (finite values), and the datapoints
    per file."""
    n = draw(st.integers(1, 30))
    names = draw(st.lists(st.from_regex(r"[a-z][a-z0-9_]{0,7}", fullmatch=True), min_size=1, max_size=3, unique=True))
    fields = {}
    for name in names:
        shape = draw(hnp.array_shapes(min_dims=0, max_dims=3, min_side=1, max_side=4))
        dtype = draw(st.sampled_from(DTYPES))
        # Finite values only: import refuses NaN and infinities by design (tests/test_hardening.py).
        finite = hnp.from_dtype(dtype, allow_nan=False, allow_infinity=False) if dtype.kind in "fc" else None
        fields[name] = draw(hnp.arrays(dtype, (n, *shape), elements=finite))
    return fields, draw(st.integers(max(1, n // 4), n))


@HEAVY
@given(gqcnn_sources())
def test_gqcnn_import_then_export_round_trips_any_fields(source: tuple[dict[str, np.ndarray], int]) -> None:
    """A gqcnn layout of random fields imports into a dataset holding exactly those arrays, and exports back to the
    same config.json and the same tensor files' arrays."""
    fields, per_file = source
    n = len(next(iter(fields.values())))
    with tempfile.TemporaryDirectory() as tmp:
        src, ds_dir, out = Path(tmp) / "src", Path(tmp) / "ds", Path(tmp) / "out"
        _write_layout(src, fields, per_file)
        import_gqcnn(src, ds_dir, progress=False, report=False)
        ds = open_dataset(ds_dir)
        assert ds.num_datapoints == n and set(ds.fields) == set(fields)
        for name, a in fields.items():
            stored = ds.read(name)
            assert stored.dtype == a.dtype and stored.shape == a.shape and array_digest(stored) == array_digest(a)
        ds.close()
        export_gqcnn(ds_dir, out, datapoints_per_file=per_file, progress=False)
        assert json.loads((out / CONFIG_FILE).read_text()) == json.loads((src / CONFIG_FILE).read_text())
        written = sorted(p.name for p in (out / TENSORS_DIR).iterdir())
        assert written == sorted(p.name for p in (src / TENSORS_DIR).iterdir())
        for name in written:
            with np.load(src / TENSORS_DIR / name) as a, np.load(out / TENSORS_DIR / name) as b:
                assert array_digest(a["arr_0"]) == array_digest(b["arr_0"]), name
