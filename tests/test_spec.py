"""Job specs: presets, Dex-Net defaults, refusal of bad specs, config hashes."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import yaml
from click.testing import CliRunner
from earlier_specs import EARLIER_GRIPPER, EARLIER_QUALITY
from pydantic import ValidationError

from factory.cli import cli
from factory.core.errors import EXIT_BAD_INPUT, EXIT_NOT_FOUND
from factory.core.gripper_spec import GripperSpec
from factory.core.spec import JobSpec, load_spec, parse_spec
from factory.core.spec_files import SpecError

MINIMAL = {"name": "t", "seed": 0}


def _with(path: str, value) -> dict:
    """MINIMAL with the dotted ``path`` set to ``value`` (sections created as needed)."""
    data = copy.deepcopy(MINIMAL)
    *parents, leaf = path.split(".")
    node = data
    for p in parents:
        node = node.setdefault(p, {})
    node[leaf] = value
    return data


def _write(tmp_path: Path, data) -> Path:
    path = tmp_path / "job.yaml"
    path.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return path


@pytest.mark.parametrize("name", ["smoke", "dexnet2-small", "dexnet2"])
def test_presets_validate(jobs_dir: Path, name: str) -> None:
    result = CliRunner().invoke(cli, ["validate", str(jobs_dir / f"{name}.yaml")])
    assert result.exit_code == 0, result.output
    assert load_spec(jobs_dir / f"{name}.yaml").name == name


def test_training_presets_validate_and_follow_the_paper(jobs_dir: Path) -> None:
    from factory.core.presets import preset_names
    from factory.training.spec import default_train_spec, load_train_spec

    assert preset_names("train") == ["gqcnn-2017", "gqcnn-heldout", "gqcnn-quick"]
    assert "gqcnn-2017" not in preset_names()  # not offered as a job
    result = CliRunner().invoke(cli, ["validate", "gqcnn-2017", "gqcnn-heldout", "gqcnn-quick"])
    assert result.exit_code == 0 and "training spec gqcnn-quick" in result.output, result.output
    paper = load_train_spec(jobs_dir / "gqcnn-2017.yaml")
    # The file writes the defaults out: it equals the default spec but for its name.
    assert paper.model_dump() == default_train_spec(name="gqcnn-2017").model_dump()
    assert (paper.batch_size, paper.epochs, paper.optimizer.momentum, paper.split) == (128, 5, 0.9, "image_wise")
    # The held-out run is the paper's recipe without two families, evaluated and checkpointed more often on a CPU.
    heldout = load_train_spec(jobs_dir / "gqcnn-heldout.yaml")
    assert heldout.exclude_families == ("mug", "toy")
    cpu_cadence = {"eval_every_epochs", "eval_max_datapoints", "normalization_max_datapoints", "checkpoint_every_steps"}
    differ = {"name", "exclude_families", *cpu_cadence}
    assert heldout.model_dump(exclude=differ) == paper.model_dump(exclude=differ)


def test_preset_scales(jobs_dir: Path) -> None:
    full = load_spec(jobs_dir / "dexnet2.yaml")
    small = load_spec(jobs_dir / "dexnet2-small.yaml")
    assert (full.objects.count, full.camera.images_per_stable_pose) == (1500, 50)
    assert (small.objects.count, small.camera.images_per_stable_pose) == (150, 50)


def test_defaults_are_dexnet2_values() -> None:
    """Values typed in from dexnet2-facts.md (and the seed overview where it gives a number)."""
    s = parse_spec(MINIMAL)
    assert s.objects.count == 1500
    assert (s.objects.target_scale_m, s.objects.scaling_mode, s.objects.mass_kg) == (0.04, "min", 1.0)
    assert s.stable_poses.min_probability == 0.01
    assert (s.gripper.max_width_m, s.gripper.finger_radius_m, s.gripper.force_limit_n) == (0.05, 0.01, 20.0)
    # the YuMi collision mesh piece by piece (facts §1.1a, to its 0.1 mm): the tip pad 1.24 cm along the jaw
    # axis with its inner face at 2.56 cm, 2.2 cm thick; the base ±4.52 × ±3.75 cm
    pad = np.array(s.gripper.finger_hulls[0].vertices_m)
    np.testing.assert_allclose(pad.min(axis=0)[1:], [0.0256, -0.011], atol=1e-4)
    np.testing.assert_allclose(pad.max(axis=0)[1:], [0.0380, 0.011], atol=1e-4)
    housing = np.array(s.gripper.palm_hulls[0].vertices_m)
    np.testing.assert_allclose(housing.max(axis=0)[1:], [0.0452, 0.0375], atol=1e-4)
    assert s.gripper.palm_boxes == () and s.gripper.opposite_finger == "turned"
    assert s.gripper.collision_mesh is None
    assert s.grasps.target_num_grasps == 100 and s.grasps.per == "object"
    # Dex-Net's own sampler and contact model with the release's µ (facts §2.1, §2.3; bench/peer/README.md §6)
    assert (s.grasps.sampler, s.grasps.contact_model, s.grasps.friction_coef) == ("dexnet", "sdf", 0.75)
    assert (s.grasps.num_cone_faces, s.grasps.grasp_dist_thresh_m, s.grasps.num_candidates) == (
        8,
        0.0025,
        500,
    )
    c = s.collision
    assert (c.max_approach_table_angle_deg, c.max_approach_offset_deg, c.num_approach_offset_samples) == (
        5,
        10,
        5,
    )
    assert (c.table_offset_m, c.approach_dist_m, c.delta_approach_m) == (0.005, 0.1, 0.005)
    q = s.quality
    assert (q.friction_coef, q.num_cone_faces, q.soft_fingers, q.torque_scaling) == (0.5, 8, True, 1000.0)
    assert (q.num_quality_samples, q.label_threshold, q.friction_variance) == (25, 0.002, 0.1)
    assert (q.sigma_grasp_trans_m, q.sigma_grasp_rot_rad) == (0.001, 0.001)
    assert (q.sigma_obj_trans_m, q.sigma_obj_rot_rad, q.sigma_obj_com_m) == (0.005, 0.01, 0.01)
    cam = s.camera
    assert cam.images_per_stable_pose == 50
    assert cam.radius_m == (0.65, 0.75) and cam.polar_rad == (0.057, 0.17)  # seed overview wins
    assert cam.azimuth_rad == (0.0, pytest.approx(2 * math.pi))
    assert cam.roll_rad == (pytest.approx(-0.2 * math.pi / 180), pytest.approx(0.2 * math.pi / 180))
    assert cam.object_offset_m == (-0.1, 0.1) and cam.focal_px == (520, 530)
    assert (cam.width_px, cam.height_px, cam.cx_px, cam.cy_px) == (600, 600, 299.5, 299.5)
    assert (s.patch.crop_px, s.patch.final_px) == (96, 32)
    n = s.noise
    assert (n.at_generation, n.gamma_shape, n.gamma_scale, n.gp_rate, n.gp_sigma_m, n.gp_scaling_factor) == (
        False,
        1000.0,
        0.001,
        0.5,
        0.005,
        4,
    )
    assert (s.storage.format, s.storage.codec, s.storage.datapoints_per_chunk) == ("zarr", "zstd", 1000)
    assert parse_spec({**MINIMAL, "storage": {"format": "hdf5"}}).storage.codec == "lzf"
    assert s.scheduler.address is None and s.scheduler.max_retries == 3


# (kind of fault, spec data, field path the message must name)
BAD_SPECS = [
    ("negative object count", _with("objects.count", -5), "objects.count"),
    (
        "zero images per stable pose",
        _with("camera.images_per_stable_pose", 0),
        "camera.images_per_stable_pose",
    ),
    ("tilt range reversed", _with("camera.polar_rad", [0.17, 0.057]), "camera.polar_rad"),
    ("radius range one-sided", _with("camera.radius_m", [0.65]), "camera.radius_m"),
    ("unknown top-level key", _with("colour", "blue"), "colour"),
    ("unknown nested key", _with("camera.fov", 60), "camera.fov"),
    ("negative sampling friction", _with("grasps.friction_coef", -0.1), "grasps.friction_coef"),
    ("negative quality friction", _with("quality.friction_coef", -1), "quality.friction_coef"),
    ("chunk size 0", _with("storage.datapoints_per_chunk", 0), "storage.datapoints_per_chunk"),
    ("unknown storage format", _with("storage.format", "parquet"), "storage.format"),
    (
        "string where a number goes",
        _with("quality.num_quality_samples", "many"),
        "quality.num_quality_samples",
    ),
    ("float where an int goes", _with("grasps.target_num_grasps", 2.5), "grasps.target_num_grasps"),
    ("missing seed", {"name": "t"}, "seed"),
    ("negative seed", _with("seed", -1), "seed"),
    ("bad job name", _with("name", "my job/1"), "name"),
    ("min width above max width", _with("gripper.min_width_m", 0.06), "min_width_m"),
    (
        "flat gripper hull",
        _with("gripper.finger_hulls", [{"vertices_m": [[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [0.01, 0.01, 0]]}]),
        "gripper.finger_hulls.0.vertices_m",
    ),
    (
        "finger of no pieces",
        _with("gripper", {"finger_boxes": [], "finger_hulls": []}),
        "finger_boxes and finger_hulls are both empty",
    ),
    ("unknown opposite finger", _with("gripper.opposite_finger", "flipped"), "gripper.opposite_finger"),
    ("another opening, YuMi's fingers", _with("gripper.max_width_m", 0.08), "placed for its 0.05 m opening"),
    ("crop larger than the image", _with("patch.crop_px", 700), "patch.crop_px"),
    ("final patch above crop", _with("patch.final_px", 128), "final_px"),
    (
        "gzip level out of range",
        {**MINIMAL, "storage": {"compression": "gzip", "compression_level": 15}},
        "compression_level",
    ),
    ("directory source without a path", _with("objects.source", "directory"), "objects.path"),
    ("unknown object family", _with("objects.families", ["can", "teapot"]), "objects.families"),
    ("near plane beyond far plane", {**MINIMAL, "camera": {"z_near_m": 5.0, "z_far_m": 1.0}}, "z_near_m"),
    ("NaN sigma", _with("quality.sigma_obj_trans_m", float("nan")), "quality.sigma_obj_trans_m"),
    ("probability above 1", _with("noise.gp_rate", 1.5), "noise.gp_rate"),
    ("bad Ray address", _with("scheduler.address", "http://head"), "scheduler.address"),
    ("zstd for HDF5 shards", {**MINIMAL, "storage": {"format": "hdf5", "compression": "zstd"}}, "storage"),
    ("unknown render backend", _with("render.backend", "vulkan"), "render.backend"),
    ("section given as a list", _with("camera", [1, 2]), "camera"),
    # Sizes past what one job can plan or a shard can hold (issue 25, 5): refused up front, not after minutes.
    ("a million objects", _with("objects.count", 1_000_000), "objects.count"),
    (
        "100,000 images per stable pose",
        _with("camera.images_per_stable_pose", 100_000),
        "camera.images_per_stable_pose",
    ),
    ("meshes of millions of faces", _with("objects.max_faces", 6_000_000), "objects.max_faces"),
]


def test_size_bounds_are_in_the_schema_with_their_reason() -> None:
    from factory.core.spec import JobSpec

    schema = JobSpec.model_json_schema()["$defs"]
    for section, name, bound in (
        ("ObjectsSpec", "count", 100_000),
        ("CameraSpec", "images_per_stable_pose", 1_000),
        ("ObjectsSpec", "max_faces", 1_000_000),
    ):
        field = schema[section]["properties"][name]
        assert field["maximum"] == bound and f"At most {bound:,}" in field["description"], (name, field)


def test_enough_kinds_of_bad_spec() -> None:
    assert len({kind for kind, _, _ in BAD_SPECS}) >= 15


@pytest.mark.parametrize(("kind", "data", "field"), BAD_SPECS, ids=[k for k, _, _ in BAD_SPECS])
def test_bad_spec_refused_naming_the_field(tmp_path: Path, kind: str, data: dict, field: str) -> None:
    path = _write(tmp_path, data)
    before = sorted(tmp_path.iterdir())
    result = CliRunner().invoke(cli, ["validate", str(path)])
    assert result.exit_code == EXIT_BAD_INPUT, result.output
    assert field in result.output, result.output
    assert str(path) in result.output
    assert sorted(tmp_path.iterdir()) == before  # nothing written


def test_error_names_value_and_allowed_range() -> None:
    with pytest.raises(SpecError) as info:
        parse_spec(_with("objects.count", -5))
    (line,) = info.value.problems
    assert "objects.count" in line and "-5" in line and "greater than or equal to 1" in line


def test_unknown_key_lists_allowed_keys() -> None:
    with pytest.raises(SpecError) as info:
        parse_spec(_with("storage.formt", "zarr"))
    (line,) = info.value.problems
    assert "storage.formt" in line and "format" in line and "datapoints_per_chunk" in line


def test_every_problem_reported_at_once() -> None:
    data = _with("objects.count", 0)
    data["storage"] = {"format": "csv", "datapoints_per_chunk": 0}
    with pytest.raises(SpecError) as info:
        parse_spec(data)
    assert len(info.value.problems) == 3


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("name: a\nseed: 1\nseed: 2\n", "duplicate key"),
        ("- name\n- seed\n", "expected a mapping"),
        ("name: a\nseed: !!python/object/apply:os.system ['true']\n", "not valid YAML"),
        ("name: [unclosed\n", "not valid YAML"),
    ],
)
def test_unsafe_or_malformed_yaml_refused(tmp_path: Path, text: str, reason: str) -> None:
    with pytest.raises(SpecError, match=reason):
        load_spec(_write(tmp_path, text))


def test_missing_file_refused(tmp_path: Path) -> None:
    result = CliRunner().invoke(cli, ["validate", str(tmp_path / "nope.yaml")])
    assert result.exit_code == EXIT_NOT_FOUND and "nope.yaml" in result.output
    # Both kinds of built-in spec are offered, since validate takes either.
    assert "job specs: " in result.output and "smoke" in result.output and "gqcnn-2017" in result.output


def test_run_with_bad_spec_writes_nothing(tmp_path: Path) -> None:
    out = tmp_path / "out"
    result = CliRunner().invoke(cli, ["run", str(_write(tmp_path, _with("objects.count", 0))), "--out", str(out)])
    assert result.exit_code == EXIT_BAD_INPUT
    assert not out.exists()


def test_config_hash_ignores_key_order_scheduler_and_storage() -> None:
    a = parse_spec({"seed": 3, "name": "t", "camera": {"width_px": 640, "height_px": 480}})
    b = parse_spec({"name": "t", "camera": {"height_px": 480, "width_px": 640}, "seed": 3})
    assert a.config_hash() == b.config_hash()
    c = parse_spec(
        {
            **MINIMAL,
            "scheduler": {"num_cpus": 7},
            "storage": {"uri": "/elsewhere", "format": "hdf5", "datapoints_per_chunk": 10},
        }
    )
    assert c.config_hash() == parse_spec(MINIMAL).config_hash()


@pytest.mark.parametrize(
    "change",
    [_with("seed", 1), _with("camera.images_per_stable_pose", 5), _with("gripper.finger_radius_m", 0.012)],
)
def test_config_hash_changes_with_data_fields(change: dict) -> None:
    assert parse_spec(change).config_hash() != parse_spec(MINIMAL).config_hash()


def test_specs_are_immutable() -> None:
    spec = parse_spec(MINIMAL)
    with pytest.raises(ValidationError, match=r"width_px\n  Instance is frozen \[type=frozen_instance"):
        spec.camera.width_px = 10  # type: ignore[misc]


def test_schema_is_json_schema_of_every_section() -> None:
    result = CliRunner().invoke(cli, ["schema"])
    assert result.exit_code == 0
    schema = json.loads(result.output)
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"  # the dialect, for editors
    jsonschema.Draft202012Validator.check_schema(schema)
    assert set(schema["properties"]) == set(JobSpec.model_fields)
    assert schema["additionalProperties"] is False
    assert schema["required"] == ["name", "seed"]


@pytest.mark.parametrize(
    ("yaml_text", "message"),
    [
        ("name: j\nseed: true\n", "seed: Input should be a valid integer"),
        ("name: j\nseed: 1.0\n", "seed: Input should be a valid integer"),
        ("name: j\nseed: '7'\n", "seed: Input should be a valid integer"),
        ("name: j\nseed: 1\nobjects: {count: true}\n", "objects.count: Input should be a valid integer"),
        ("name: j\nseed: 1\ncamera: {images_per_stable_pose: '7'}\n", "camera.images_per_stable_pose"),
        ("name: j\nseed: 1\nnoise: {at_generation: 1}\n", "noise.at_generation: Input should be a valid boolean"),
        ("name: j\nseed: 1\nquality: {label_threshold: '0.002'}\n", "quality.label_threshold"),
    ],
)
def test_types_are_strict(tmp_path: Path, yaml_text: str, message: str) -> None:
    with pytest.raises(SpecError) as info:
        load_spec(_write(tmp_path, yaml_text))
    assert message in str(info.value)


def test_a_float_field_still_takes_an_integer_and_hashes_alike(tmp_path: Path) -> None:
    a = load_spec(_write(tmp_path, "name: j\nseed: 1\nquality: {friction_coef: 1}\n"))
    b = parse_spec({"name": "j", "seed": 1, "quality": {"friction_coef": 1.0}})
    assert a.quality.friction_coef == 1.0 and a.config_hash() == b.config_hash()


def test_yaml_alias_bombs_are_refused_quickly(tmp_path: Path) -> None:
    import time

    lines = ["name: j", "seed: 1", "a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [*a{i - 1}, *a{i - 1}, *a{i - 1}, *a{i - 1}, *a{i - 1}]" for i in range(1, 12)]
    path = _write(tmp_path, "\n".join(lines) + "\n")  # 10 · 5^11 ≈ 4.9e8 nodes when expanded
    start = time.perf_counter()
    with pytest.raises(SpecError, match="expands to more than 100,000 nodes"):
        load_spec(path)
    assert time.perf_counter() - start < 5
    with pytest.raises(SpecError, match="expands to more than"):
        load_spec(_write(tmp_path, "name: j\nseed: 1\nloop: &l [*l]\n"))  # a list that contains itself


def test_non_utf8_files_and_long_values(tmp_path: Path) -> None:
    path = tmp_path / "latin1.yaml"
    path.write_bytes("name: caf\xe9\nseed: 1\n".encode("latin-1"))
    with pytest.raises(SpecError, match=r"not UTF-8 text \(byte 0xe9 at offset 9\)"):
        load_spec(path)
    with pytest.raises(SpecError) as info:
        load_spec(_write(tmp_path, f"name: j\nseed: 1\nobjects: {{count: '{'9' * 5000}'}}\n"))
    assert len(str(info.value)) < 600 and "(5,002 characters)" in str(info.value)


def test_validate_refuses_what_run_would_refuse(tmp_path: Path) -> None:
    path = _write(tmp_path, f"name: j\nseed: 1\nobjects: {{source: directory, path: {tmp_path / 'absent'}}}\n")
    result = CliRunner().invoke(cli, ["validate", str(path)])
    assert result.exit_code == EXIT_BAD_INPUT
    assert "objects (directory): object directory not found" in result.output


def test_exponent_floats_without_a_dot_are_numbers(tmp_path: Path) -> None:
    spec = load_spec(_write(tmp_path, "name: j\nseed: 1\nquality: {wrench_regularizer: 1e-10, torque_scaling: 1E3}\n"))
    assert spec.quality.wrench_regularizer == 1e-10 and spec.quality.torque_scaling == 1000.0
    # With a dot but an unsigned exponent (YAML 1.1 wants `1.0e+9`), and with no digit before the dot.
    text = "name: j\nseed: 1\nnoise: {gamma_shape: 1.0e9, gamma_scale: .5E-9}\n"
    spec = load_spec(_write(tmp_path, text))
    assert spec.noise.gamma_shape == 1.0e9 and spec.noise.gamma_scale == 0.5e-9
    # A spec written as JSON (json.dumps writes 1e-10) reads back as itself.
    full = parse_spec({"name": "j", "seed": 1})
    assert load_spec(_write(tmp_path, json.dumps(full.model_dump(mode="json")))) == full


# Fields inside the config hash and outside it, of both kinds of spec: each once NaN, +inf and -inf.
NON_FINITE_FIELDS = [
    ("camera", "cx_px"),
    ("quality", "label_threshold"),
    ("quality", "torque_scaling"),
    ("quality", "wrench_norm_thresh"),
    ("noise", "gamma_shape"),
    ("scheduler", "shard_timeout_s"),
]


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize(("section", "field"), NON_FINITE_FIELDS)
def test_non_finite_numbers_are_refused_in_every_field_naming_it(section, field, value, tmp_path):
    with pytest.raises(SpecError, match=rf"{section}\.{field}: Input should be a finite number"):
        parse_spec({"name": "x", "seed": 1, section: {field: value}})
    text = {math.inf: ".inf", -math.inf: "-.inf"}.get(value, ".nan")
    path = tmp_path / "job.yaml"
    path.write_text(f"name: x\nseed: 1\n{section}:\n  {field}: {text}\n")
    for args in (["validate", str(path)], ["validate", "-q", str(path)]):  # quiet or not: refused, no traceback
        result = CliRunner().invoke(cli, args)
        assert result.exit_code == EXIT_BAD_INPUT and f"{section}.{field}" in result.output, result.output


def test_non_finite_numbers_are_refused_in_training_specs():
    from factory.training.spec import parse_train_spec

    for data in ({"augment": {"noise_model": {"gamma_shape": math.inf}}}, {"eval_every_epochs": math.nan}):
        with pytest.raises(SpecError, match="Input should be a finite number"):
            parse_train_spec({"kind": "train", **data})


def test_no_timeout_is_said_with_null():
    assert (
        parse_spec({"name": "x", "seed": 1, "scheduler": {"shard_timeout_s": None}}).scheduler.shard_timeout_s is None
    )


@pytest.mark.parametrize("camera", [{"cx_px": 1e300}, {"cy_px": -1.0}, {"width_px": 100, "cx_px": 299.5}])
def test_a_principal_point_off_the_image_is_refused(camera):
    """Such a camera looks away from the object: the job would make no datapoint, with exit 0."""
    with pytest.raises(SpecError, match=r"c[xy]_px \(.*\) must lie on the image"):
        parse_spec({"name": "x", "seed": 1, "camera": camera})


def test_set_overrides_fields_validated_like_the_file(tmp_path: Path) -> None:
    """`--set key.path=value` (YAML values) on validate: applied in order, the result validated like a file; an
    unknown field or a bad value is refused naming it, a malformed override naming the override."""
    runner = CliRunner()
    args = ["validate", "smoke", "--resolved", "--set", "camera.images_per_stable_pose=7"]
    result = runner.invoke(cli, [*args, "--set", "objects.families=[can, mug]", "--set", "scheduler.address=null"])
    assert result.exit_code == 0, result.output
    resolved = json.loads(result.stdout)
    assert resolved["camera"]["images_per_stable_pose"] == 7 and resolved["objects"]["families"] == ["can", "mug"]
    for bad, needle in (
        ("camera.nope=3", "camera.nope"),
        ("camera.images_per_stable_pose=0", "camera.images_per_stable_pose"),
        ("no-equals-sign", "--set 'no-equals-sign': expected key.path=value"),
        ("seed.inner=1", "--set 'seed.inner=1': seed is a value, not a section"),
    ):
        result = runner.invoke(cli, ["validate", "smoke", "--set", bad])
        assert result.exit_code == EXIT_BAD_INPUT and needle in result.output, (bad, result.output)


def test_set_reaches_a_training_run_and_its_record(separable_dataset, tmp_path: Path) -> None:
    run = tmp_path / "run"
    result = CliRunner().invoke(
        cli,
        ["train", str(separable_dataset), "--out", str(run), "--config", "gqcnn-quick", "--no-progress", "--json"]
        + ["--set", "max_steps=2", "--set", "batch_size=32", "--set", "optimizer.momentum=0.8"]
        + ["--set", "model.variant=head"],
    )
    assert result.exit_code == 0, result.output
    spec = json.loads((run / "train.json").read_text())["spec"]
    assert (spec["max_steps"], spec["batch_size"], spec["optimizer"]["momentum"]) == (2, 32, 0.8)
    summary = json.loads(result.stdout)  # --json: the summary alone on stdout
    assert summary["steps"] == 2 and summary["run"] == str(run.resolve()) and "val_accuracy" in summary["final"]


def test_the_license_is_recorded_but_not_hashed() -> None:
    """A dataset's license changes no array: the same config hash with and without it; an id that is not an SPDX
    token is refused."""
    plain = parse_spec({"name": "j", "seed": 1})
    licensed = parse_spec({"name": "j", "seed": 1, "license": "CC-BY-4.0"})
    assert licensed.license == "CC-BY-4.0" and plain.license is None
    assert licensed.config_hash() == plain.config_hash() and licensed.config_hash(1) == plain.config_hash(1)
    with pytest.raises(SpecError, match="license"):
        parse_spec({"name": "j", "seed": 1, "license": "see the file LICENSE"})


def test_a_gripper_spec_that_sets_boxes_or_hulls_means_only_what_it_gives() -> None:
    """The default YuMi boxes and hulls are one default per finger and per palm: a user's own finger boxes are not
    joined by YuMi's hulls, nor a user's palm hull by boxes."""
    box = {"x_m": [-0.05, 0.01], "y_m": [0.026, 0.036], "z_m": [-0.01, 0.01]}
    own = parse_spec({**MINIMAL, "gripper": {"finger_boxes": [box]}}).gripper
    assert len(own.finger_boxes) == 1 and own.finger_hulls == ()
    assert own.palm_hulls == GripperSpec().palm_hulls  # the palm pair left alone keeps its default
    cube = [[x, y, z] for x in (-0.2, -0.1) for y in (-0.04, 0.04) for z in (-0.03, 0.03)]
    palm = parse_spec({**MINIMAL, "gripper": {"palm_hulls": [{"vertices_m": cube}]}}).gripper
    assert palm.palm_boxes == () and len(palm.palm_hulls) == 1 and palm.finger_hulls == GripperSpec().finger_hulls
    # emptying one kind leaves the other: no hulls on YuMi's finger leaves its root boxes
    rootless = parse_spec({**MINIMAL, "gripper": {"finger_hulls": []}}).gripper
    assert rootless.finger_hulls == () and rootless.finger_boxes == GripperSpec().finger_boxes
    # both given, as every recorded spec holds them: each as given
    both = parse_spec({**MINIMAL, "gripper": {"finger_boxes": [box], "finger_hulls": []}}).gripper
    assert len(both.finger_boxes) == 1 and both.finger_hulls == ()


def test_another_opening_needs_its_own_fingers_or_a_mesh() -> None:
    with pytest.raises(SpecError, match="placed for its 0.05 m opening"):
        parse_spec({**MINIMAL, "gripper": {"max_width_m": 0.08}})
    mesh = {"path": "gripper.obj", "sha256": "0" * 64}
    assert parse_spec({**MINIMAL, "gripper": {"max_width_m": 0.08, "collision_mesh": mesh}}).gripper.max_width_m == 0.08
    box = {"x_m": [-0.05, 0.01], "y_m": [0.04, 0.05], "z_m": [-0.01, 0.01]}
    assert parse_spec({**MINIMAL, "gripper": {"max_width_m": 0.08, "finger_boxes": [box]}}).gripper.finger_hulls == ()


def test_a_recorded_spec_without_the_later_fields_means_the_behaviour_it_was_made_with() -> None:
    """job.json and dataset.json written before grasps.sampler and grasps.contact_model existed hold neither: read
    back, they are the sampler and contact model of that time, not today's defaults, and hash as they did."""
    from factory.core.spec import ADDED_WITH_EARLIER_BEHAVIOUR, parse_recorded_spec

    old = parse_spec({**MINIMAL, "grasps": {"sampler": "factory", "contact_model": "mesh", "friction_coef": 0.6}})
    recorded = old.model_dump(mode="json")
    del recorded["grasps"]["sampler"], recorded["grasps"]["contact_model"]
    back = parse_recorded_spec(recorded, "job.json")
    assert (back.grasps.sampler, back.grasps.contact_model) == ("factory", "mesh")
    assert back == old and back.config_hash() == old.config_hash()
    # the gripper of the time: boxes only, the −y finger mirrored; read back as that, and hashed without the
    # fields that came later
    old = parse_spec({**MINIMAL, "gripper": EARLIER_GRIPPER})
    assert (old.gripper.finger_hulls, old.gripper.palm_hulls) == ((), ())
    recorded = old.model_dump(mode="json")
    for name in ("finger_hulls", "palm_hulls", "opposite_finger"):
        del recorded["gripper"][name]
        assert name not in old.data_config()["gripper"]
    back = parse_recorded_spec(recorded, "job.json")
    assert back == old and back.config_hash() == old.config_hash()
    assert back.config_hash() != parse_spec(recorded).config_hash()  # as a new spec: fingers turned
    # and the robust metric of the time: the object moved rigidly, fresh draws for every sample
    old = parse_spec({**MINIMAL, "quality": EARLIER_QUALITY})
    recorded = old.model_dump(mode="json")
    del recorded["quality"]["object_perturbation"], recorded["quality"]["obj_prealloc_samples"]
    back = parse_recorded_spec(recorded, "job.json")
    assert (back.quality.object_perturbation, back.quality.obj_prealloc_samples) == ("rigid", 0)
    assert back == old and back.config_hash() == old.config_hash()
    assert {(section, name) for section, name, _ in ADDED_WITH_EARLIER_BEHAVIOUR} == {
        ("grasps", "sampler"),
        ("grasps", "contact_model"),
        ("gripper", "finger_hulls"),
        ("gripper", "palm_hulls"),
        ("gripper", "opposite_finger"),
        ("quality", "object_perturbation"),
        ("quality", "obj_prealloc_samples"),
    }
    # the same record read as a new spec takes today's defaults, so it is another config
    fresh = parse_spec(recorded)
    assert (fresh.grasps.sampler, fresh.grasps.contact_model) == ("dexnet", "sdf")
    assert fresh.config_hash() != old.config_hash()
    # a record that holds the fields keeps them
    new = parse_spec(MINIMAL)
    assert parse_recorded_spec(new.model_dump(mode="json"), "job.json") == new


def test_summaries_name_the_sampler_its_friction_and_the_contact_model() -> None:
    text = parse_spec(MINIMAL).grasps.sampling_text()
    assert text == "up to 100 per object, Dex-Net's sampler at µ 0.75, distance-grid contacts"
    overview = {"sampler": "factory", "contact_model": "mesh", "friction_coef": 0.6, "per": "stable_pose"}
    text = parse_spec({**MINIMAL, "grasps": overview}).grasps.sampling_text()
    assert text == (
        "up to 100 per stable pose, the seed overview's sampler at µ 0.6 raised when too few, ray-cast contacts"
    )
    fixed = parse_spec({**MINIMAL, "grasps": {**overview, "friction_step": 0.0}}).grasps.sampling_text()
    assert "raised" not in fixed


def test_a_difference_names_long_values_by_size_and_digest() -> None:
    """A refusal to mix an older output with today's gripper must stay readable: hull point lists are named, not
    printed, and two long values that differ are told apart."""
    from factory.core.spec_files import spec_differences

    old = parse_spec({**MINIMAL, "gripper": EARLIER_GRIPPER}).model_dump(mode="json")
    today = parse_spec(MINIMAL).model_dump(mode="json")
    lines = spec_differences(old, today)
    assert "gripper.opposite_finger: 'mirrored' → 'turned'" in lines
    hulls = next(line for line in lines if line.startswith("gripper.palm_hulls: "))
    assert hulls.startswith("gripper.palm_hulls: [] → <3 items, sha256 ") and all(len(line) < 300 for line in lines)
    boxes = next(line for line in lines if line.startswith("gripper.finger_boxes: "))
    before, after = boxes.removeprefix("gripper.finger_boxes: ").split(" → ")
    assert before.startswith("<4 items, sha256 ") and after.startswith("<3 items, sha256 ") and before != after


def test_a_recorded_section_alone_reads_as_what_it_was_made_with() -> None:
    """train.json and a dataset's config keep the gripper section on its own (planning reads it): read back, an
    older one is the four-box gripper with mirrored fingers, not today's pieces."""
    from factory.core.spec import recorded_section

    old = parse_spec({**MINIMAL, "gripper": EARLIER_GRIPPER}).gripper
    recorded = old.model_dump(mode="json")
    for name in ("finger_hulls", "palm_hulls", "opposite_finger"):
        del recorded[name]
    assert GripperSpec.model_validate(recorded_section("gripper", recorded)) == old
    assert GripperSpec.model_validate(recorded).opposite_finger == "turned"  # what a plain read would make of it
    assert recorded_section("patch", {"crop_px": 96}) == {"crop_px": 96}
    assert recorded_section("gripper", "damaged") == "damaged"  # left for validation to refuse
