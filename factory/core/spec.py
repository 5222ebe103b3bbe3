"""Job specs: the declarative, validated description of one dataset-generation job.

A job spec is a YAML file read with a safe loader into :class:`JobSpec`. Every default is the
Dex-Net 2.0 value of ``../shared/reference/dexnet2-facts.md``; each field's description names its
source. Where sources conflict, the seed overview (``seed-dexnet2-overview.txt``) wins where it gives
a number, otherwise the 2017 release (``DN-rel``). Units are SI (metres, newtons, radians, kilograms)
unless a field name says otherwise (``_deg``, ``_px``).

Unknown keys, wrong types and out-of-range values are refused: :func:`load_spec` raises
:class:`SpecError`, whose message names the file, each field path, the value and what is allowed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, Literal, get_args

from pydantic import (
    Field,
    StrictBool,
    StrictFloat,
    StrictInt,
    ValidationError,
    model_validator,
)

from factory.core.gripper_spec import GripperSpec
from factory.core.hashing import canonical_json, sha256_hex
from factory.core.spec_files import SpecError, apply_overrides, describe_errors, read_yaml
from factory.core.spec_types import (
    ConeFaces,
    Friction,
    Interval,
    NonNegativeLength,
    PositiveLength,
    Probability,
    Sigma,
    SpecSection,
)

# The procedural categories (`workers.objects.procedural.FAMILIES`): 3DNet-like household classes and KIT-like
# groceries.
ObjectFamily = Literal[
    "bottle",
    "mug",
    "can",
    "kitchenware",
    "tool",
    "utensil",
    "toy",
    "vehicle",
    "furniture",
    "electronics",
    "fruit",
    "grocery",
]
OBJECT_FAMILIES: tuple[str, ...] = get_args(ObjectFamily)


class ObjectsSpec(SpecSection):
    """Where the objects come from and how each mesh is prepared."""

    source: Literal["procedural", "directory", "pybullet_random_urdfs"] = Field(
        "procedural",
        description="procedural: the seeded built-in catalog; directory: user meshes under `path`; "
        "pybullet_random_urdfs: the 1,000 random_urdfs of pybullet_data (optional extra).",
    )
    count: StrictInt = Field(
        1500,
        ge=1,
        le=100_000,
        description="Number of objects (Dex-Net 2.0: 1,500). For directory and pybullet sources, the first "
        "`count` objects in sorted order. At most 100,000 (our bound, 67 times Dex-Net's): the driver plans and "
        "tracks every object and stable pose of a job in memory and in plan.json; run a larger campaign as "
        "several jobs.",
    )
    path: str | None = Field(None, description="Directory of meshes (OBJ/STL/PLY/OFF/GLB/URDF); source=directory only.")
    families: tuple[ObjectFamily, ...] | None = Field(
        None,
        min_length=1,
        description="Procedural families to draw from (null: all of them), each object going to the family furthest "
        "below its share of the catalog; the shares follow Dex-Net's 3DNet and KIT category mix "
        "(`workers.objects.procedural.FAMILIES` weights), renormalised over the families named.",
    )
    target_scale_m: StrictFloat = Field(
        0.04,
        gt=0.0,
        le=1.0,
        description="Size the scaling mode sets, in metres. DN-rel api_defaults obj_target_scale 0.040 "
        "(the RSS paper's 'fit within a 5 cm gripper width' conflicts; the release value is taken).",
    )
    scaling_mode: Literal["min", "max", "none"] = Field(
        "min",
        description="Which bounding-box dimension is scaled to target_scale_m (DN-rel obj_scaling_mode 'min'); "
        "none keeps the mesh's own scale.",
    )
    mass_kg: StrictFloat = Field(1.0, gt=0.0, le=1000.0, description="Object mass (DN-rel default_mass 1.0 kg).")

    def scaling_text(self) -> str:
        """What the scaling does, in words (job summaries and cards)."""
        if self.scaling_mode == "none":
            return "kept at the mesh's own scale (metres)"
        side = "smallest" if self.scaling_mode == "min" else "largest"
        return f"{side} extent scaled to {self.target_scale_m * 100:g} cm"

    max_faces: StrictInt = Field(
        200_000,
        ge=4,
        le=1_000_000,
        description="Meshes with more faces are quarantined (our choice, to bound per-object time and memory). At "
        "most 1,000,000: preparing a mesh (repair, convex hull, stable poses) grows with its faces; simplify larger "
        "meshes first.",
    )
    repair_cells: StrictInt = Field(
        64,
        ge=8,
        le=256,
        description="An open or non-manifold piece whose holes cannot be filled is rebuilt as the zero level set "
        "of its winding-number signed distance, sampled on a grid of this many cells across the piece's largest "
        "extent (our choice, from bench/bench_repair.py, which compares it with Dex-Net's 100 cells in shape error "
        "and time).",
    )
    repair_simplify: StrictFloat = Field(
        0.1,
        ge=0.0,
        le=1.0,
        description="A remeshed piece is then simplified (manifold3d) wherever that moves its surface by less than "
        "this fraction of a grid cell (our choice: 0.1 cuts marching cubes' faces about threefold at a volume change "
        "under 0.5 %, which downstream ray casting and collision checks pay for; 0 keeps every face).",
    )


class StablePosesSpec(SpecSection):
    """Which quasi-static resting poses of each object are used."""

    min_probability: StrictFloat = Field(
        0.01,
        ge=0.0,
        lt=1.0,
        description="Keep poses with probability above this (DN api_defaults stp_min_prob 0.01; the generator's "
        "stable_pose_min_p 0.0 only saw poses the database had already pruned at 0.01).",
    )
    merge_tolerance: StrictFloat = Field(
        0.01,
        ge=0.0,
        le=0.5,
        description="Poses whose resting shapes differ only by a rotation about the table normal are merged and "
        "their probabilities summed. Two poses match when their rotation-invariant signatures (centre-of-mass "
        "height, top height, inertia seen from the table) agree within this relative tolerance (our choice; Dex-Net "
        "merged nothing. Unmerged, a round object gets one pose per hull facet above the probability floor, so its "
        "pose count, and its share of the datapoints, follow the mesh's tessellation; 0 turns merging off).",
    )
    max_per_object: StrictInt = Field(
        20,
        ge=1,
        le=1000,
        description="Keep at most this many poses, most probable first (our choice; with p > 0.01 at most 99 "
        "poses exist, and Dex-Net did not cap).",
    )


class GraspSamplingSpec(SpecSection):
    """The antipodal grasp sampler (DN grasp_sampler.py AntipodalGraspSampler)."""

    target_num_grasps: StrictInt = Field(
        100,
        ge=1,
        le=10_000,
        description="Grasps kept (RSS: up to 100 per object; DN-rel target_num_grasps 100).",
    )
    per: Literal["object", "stable_pose"] = Field(
        "object",
        description="object: target_num_grasps per object, as the paper; stable_pose: per "
        "stable pose, as the seed overview words it (about five times as many datapoints).",
    )
    num_candidates: StrictInt = Field(
        500, ge=1, le=1_000_000, description="Candidates drawn per sampling round (seed overview: O(500))."
    )
    friction_coef: Friction = Field(
        0.75,
        description="Friction coefficient µ of the sampling cone (DN-rel sampling_friction_coef 0.75, the µ of the "
        "sampler Dex-Net's code runs). The seed overview and the RSS supplement give 0.6, raised when too few "
        "grasps are found: the SUP's Algorithm 1, which is sampler: factory; set friction_coef: 0.6 with it for "
        "that description. The labels are judged by Dex-Net's code (bench/peer/README.md §6), so its µ is the "
        "default.",
    )
    friction_step: Friction = Field(
        0.2,
        description="Raise the sampling friction by this when a round finds too few grasps (SUP Algorithm 1's "
        "δµ = 0.2; our choice of schedule, the release raised none).",
    )
    max_friction_coef: Friction = Field(1.0, description="Upper bound for the raised sampling friction (SUP: 1.0).")
    num_cone_faces: ConeFaces = Field(8, description="Friction-cone faces (DN-rel num_cone_faces 8).")
    max_sampling_iters: StrictInt = Field(
        10, ge=1, le=100, description="Sampling rounds (DN-rel max_grasp_sampling_iters 10)."
    )
    grasp_dist_thresh_m: NonNegativeLength = Field(
        0.0025, description="De-duplication distance (DN-rel grasp_dist_thresh 0.0025)."
    )
    grasp_dist_alpha: StrictFloat = Field(
        0.05,
        ge=0.0,
        le=1.0,
        description="Weight of the axis-angle term in the grasp distance ‖c1 − c2‖ + α·(2/π)·arccos|a1·a2| "
        "(DN grasp.py ParallelJawPtGrasp3D.distance, α = 0.05).",
    )
    min_contact_dist_m: NonNegativeLength = Field(0.0, description="Minimum contact separation (DN-rel 0.0).")
    contact_model: Literal["mesh", "sdf"] = Field(
        "sdf",
        description="How the jaws find their contacts, in the sampler and in every sample of the robust metric. "
        "sdf: Dex-Net's model, a 100³ grid of the distance to the surface (dx = longest extent / 90) marched "
        "along each jaw's line of action, sub-cell contacts from a quadratic fit, normals from a plane fit over "
        "1.5 cells (workers/grasps/sdf.py). mesh: ray casts against the triangles, face normals (cheaper when "
        "sampler is factory: no grid is built). The default is the model of Dex-Net's code (bench/peer/README.md "
        "§6 compares both with it).",
    )
    sampler: Literal["factory", "dexnet"] = Field(
        "dexnet",
        description="dexnet: Dex-Net's own AntipodalGraspSampler on its distance grid "
        "(workers/grasps/dexnet_sampler.py): 100 band nodes × 2 jittered points per call, half the directions "
        "reversed, grasps stored at the grid search's midpoint, the release's approach check, max_sampling_iters "
        "calls, shuffled and cut to the target; num_candidates and friction_step are not used. factory: the seed "
        "overview's uniform rejection sampling (area-uniform points on the mesh, the second contact by ray "
        "casting, friction raised by friction_step when a round finds too few). The default is the sampler of "
        "Dex-Net's code: which grasps the sampler keeps is the largest part of the difference between the two "
        "samplers' labels (bench/peer/README.md §6).",
    )

    def sampling_text(self) -> str:
        """What the sampler does, in words (job summaries and cards)."""
        sampler = "Dex-Net's sampler" if self.sampler == "dexnet" else "the seed overview's sampler"
        raised = " raised when too few" if self.sampler == "factory" and self.friction_step > 0 else ""
        contacts = "distance-grid contacts" if self.contact_model == "sdf" else "ray-cast contacts"
        return (
            f"up to {self.target_num_grasps} per {self.per.replace('_', ' ')}, {sampler} at µ "
            f"{self.friction_coef:g}{raised}, {contacts}"
        )

    @model_validator(mode="after")
    def _friction(self) -> GraspSamplingSpec:
        if self.friction_coef > self.max_friction_coef:
            raise ValueError(
                f"friction_coef ({self.friction_coef}) must not exceed max_friction_coef ({self.max_friction_coef})"
            )
        return self


class CollisionSpec(SpecSection):
    """Table alignment and approach collision checking (DN generate_gqcnn_dataset.yaml)."""

    max_approach_table_angle_deg: StrictFloat = Field(
        5.0, gt=0.0, le=90.0, description="Drop grasps whose approach is further off the table normal (5°)."
    )
    max_approach_offset_deg: StrictFloat = Field(
        10.0, ge=0.0, le=90.0, description="Largest approach-angle offset tried (max_approach_offset 10°)."
    )
    num_approach_offset_samples: StrictInt = Field(
        5, ge=1, le=101, description="Offsets tried, evenly spaced over ±max (num_approach_offset_samples 5)."
    )
    approach_angle_samples: StrictInt = Field(
        64, ge=4, le=4096, description="Angles searched to align the approach with the table (grasp.py: 64)."
    )
    table_offset_m: NonNegativeLength = Field(
        0.005,
        description="The table sits this far below the support plane (collision_checking table_offset 0.005).",
    )
    approach_dist_m: NonNegativeLength = Field(0.1, description="Length of the checked approach path (0.1 m).")
    delta_approach_m: PositiveLength = Field(0.005, description="Step along the approach path (0.005 m: 21 poses).")


class QualitySpec(SpecSection):
    """Robust Ferrari–Canny labels (DN-rel api_defaults robust_ferrari_canny, the release column)."""

    friction_coef: Friction = Field(0.5, description="Mean friction coefficient of the quality metric (0.5).")
    num_cone_faces: ConeFaces = Field(8, description="Friction-cone faces of the metric (8).")
    soft_fingers: StrictBool = Field(True, description="Add soft-finger torsion wrenches (soft_fingers 1).")
    torque_scaling: StrictFloat = Field(1000.0, gt=0.0, description="Torque scaling of the robust metric (1000.0).")
    ferrari_canny_torque_scaling: StrictFloat = Field(
        100.0, gt=0.0, description="Torque scaling of the stored deterministic `ferrari_canny` (DN-rel: 100)."
    )
    wrench_norm_thresh: StrictFloat = Field(
        0.001,
        gt=0.0,
        description="Dex-Net's QP tolerance for 'origin inside the wrench hull' (0.001). Recorded for provenance: "
        "ε here comes exactly from the hull's facet planes, which need no tolerance.",
    )
    wrench_regularizer: StrictFloat = Field(
        1e-10, ge=0.0, description="Dex-Net's QP regulariser (1e-10); recorded, unused by the facet-plane method."
    )
    num_quality_samples: StrictInt = Field(25, ge=1, le=10_000, description="Monte-Carlo samples per grasp (25).")
    sigma_grasp_trans_m: Sigma = Field(0.001, description="Gripper centre std, metres (0.001).")
    sigma_grasp_rot_rad: Sigma = Field(0.001, description="Gripper axis rotation std, radians (0.001).")
    sigma_obj_trans_m: Sigma = Field(0.005, description="Object translation std, metres (0.005).")
    sigma_obj_rot_rad: Sigma = Field(0.01, description="Object rotation std, radians (0.01).")
    sigma_obj_com_m: Sigma = Field(0.01, description="Centre-of-mass offset std, metres (0.01).")
    sigma_gripper_width_m: Sigma = Field(
        0.0001,
        description="Gripper opening std, metres. DN-rel sigma_gripper_open_width is 0.01, which "
        "ParallelJawGraspPoseGaussianRV passes to norm() as σ², so the std is 1e-4 m. (Its approach-angle σ is "
        "not modelled: the metric does not check the approach, so nothing reads the angle.)",
    )
    torque_scaling_variance: StrictFloat = Field(
        10.0,
        ge=0.0,
        le=1e6,
        description="Torque-scaling VARIANCE (DN-rel sigma_torque_scaling 10, passed as a covariance like the "
        "friction's: std ≈ 3.16 about torque_scaling).",
    )
    friction_variance: StrictFloat = Field(
        0.1,
        ge=0.0,
        le=10.0,
        description="Friction VARIANCE (the release yaml's sigma_friction_coef is passed as a covariance: "
        "0.1 gives std ≈ 0.316).",
    )
    friction_clip: Literal["nonnegative", "unit"] = Field(
        "nonnegative",
        description="nonnegative: clip sampled friction at 0 (release code); unit: truncate to [0, 1] "
        "(RSS supplement). The release is taken.",
    )
    object_perturbation: Literal["dexnet", "rigid"] = Field(
        "dexnet",
        description="How a sampled object pose (R, t) and centre-of-mass offset z act. 'dexnet', as its code does: "
        "GraspableObject3D.transform moves the mesh, and the centre of mass with it, by δ(x) = Rᵀx + t, but "
        "Sdf3D.transform gives the distance grid, the surface the jaws close on, δ⁻¹; so relative to the surface "
        "touched the centre of mass sits at δ(δ(z)) ≈ z + 2t (bench/peer/replay_metric.py replays Dex-Net's own "
        "draws through this metric and gets its ε sample by sample). 'rigid': surface and centre of mass move "
        "together, as one rigid body. Added after jobs were made: a recorded spec without it is 'rigid'.",
    )
    obj_prealloc_samples: StrictInt = Field(
        10,
        ge=0,
        le=1_000,
        description="Object perturbations drawn once for all the grasps labelled together (an object's grasps in "
        "the grasp stage) and cycled: sample k of every grasp uses draw k mod this many (DN-rel obj_uncertainty "
        "num_prealloc_samples 10, which autolab_core's RandomVariable draws when the object's quality function is "
        "built). 0: fresh draws for every grasp and sample. Added after jobs were made: a recorded spec without "
        "it is 0.",
    )
    label_threshold: StrictFloat = Field(
        0.002, ge=0.0, description="δ: a grasp is positive when collision-free and robust ε > δ (RSS: 0.002)."
    )


TWO_PI = 2.0 * math.pi


class CameraSpec(SpecSection):
    """Virtual camera sampled per rendered image (DN UniformPlanarWorksurfaceImageRandomVariable)."""

    images_per_stable_pose: StrictInt = Field(
        50,
        ge=1,
        le=1_000,
        description="Rendered images per stable pose: 50 in DN-rel (its 6.7 M); DN HEAD's 5 gave ~1 M. At most "
        "1,000 (our bound, 20 times Dex-Net's): a shard, one stable pose, is rendered and held whole before it "
        "commits, about 4 kB per image and grasp (0.4 GB at 1,000 images of 100 grasps).",
    )
    radius_m: Interval[Annotated[StrictFloat, Field(ge=0.01, le=100.0, allow_inf_nan=False)]] = Field(
        (0.65, 0.75), description="Camera distance U[0.65, 0.75] m."
    )
    azimuth_rad: Interval[Annotated[StrictFloat, Field(ge=-TWO_PI, le=TWO_PI, allow_inf_nan=False)]] = Field(
        (0.0, TWO_PI), description="Azimuth U[0, 2π)."
    )
    polar_rad: Interval[Annotated[StrictFloat, Field(ge=0.0, le=math.pi / 2, allow_inf_nan=False)]] = Field(
        (0.057, 0.17),
        description="Polar tilt from the table normal, U[0.057, 0.17] rad (seed overview). DN's yaml had "
        "U[0.1°, 5°] and the RSS supplement [0.05π, 0.1π]: both expressible here.",
    )
    roll_rad: Interval[Annotated[StrictFloat, Field(ge=-math.pi, le=math.pi, allow_inf_nan=False)]] = Field(
        (-math.radians(0.2), math.radians(0.2)), description="Camera roll U[−0.2°, 0.2°]."
    )
    object_offset_m: Interval[Annotated[StrictFloat, Field(ge=-10.0, le=10.0, allow_inf_nan=False)]] = Field(
        (-0.1, 0.1), description="Planar object offset, x and y each U[−0.1, 0.1] m."
    )
    focal_px: Interval[Annotated[StrictFloat, Field(ge=1.0, le=100_000.0, allow_inf_nan=False)]] = Field(
        (520.0, 530.0), description="Focal length fx = fy ~ U[520, 530] px, drawn per image."
    )
    width_px: StrictInt = Field(600, ge=8, le=8192, description="Image width (600).")
    height_px: StrictInt = Field(600, ge=8, le=8192, description="Image height (600).")
    cx_px: StrictFloat = Field(299.5, description="Principal point x before the shift (299.5), on the image.")
    cy_px: StrictFloat = Field(299.5, description="Principal point y before the shift (299.5), on the image.")
    z_near_m: PositiveLength = Field(0.05, description="Near clipping plane (meshrender z_near 0.05 m).")
    z_far_m: StrictFloat = Field(100.0, gt=0.0, le=10_000.0, description="Far clipping plane (meshrender z_far 100 m).")

    @model_validator(mode="after")
    def _clipping(self) -> CameraSpec:
        if self.z_near_m >= self.z_far_m:
            raise ValueError(f"z_near_m ({self.z_near_m}) must be smaller than z_far_m ({self.z_far_m})")
        if self.radius_m[0] <= self.z_near_m:
            raise ValueError(f"radius_m starts at {self.radius_m[0]}, inside z_near_m ({self.z_near_m})")
        # A principal point off the image points the camera away from the object: every datapoint would be lost.
        for name, value, size in (("cx_px", self.cx_px, self.width_px), ("cy_px", self.cy_px, self.height_px)):
            if not 0.0 <= value <= size - 1:
                raise ValueError(f"{name} ({value}) must lie on the image, 0 … {size - 1} px (width/height {size})")
        return self


class RenderSpec(SpecSection):
    """Depth renderer."""

    backend: Literal["auto", "osmesa", "egl", "embree"] = Field(
        "auto",
        description="auto: EGL where a GPU driver exists, else OSMesa, else Embree ray casting; or name one. "
        "PYOPENGL_PLATFORM overrides auto.",
    )


class PatchSpec(SpecSection):
    """The grasp-aligned image cut around each projected grasp (DN generate_gqcnn_dataset.yaml gqcnn)."""

    crop_px: StrictInt = Field(96, ge=2, le=4096, description="Crop size before resizing (crop_width 96).")
    final_px: StrictInt = Field(32, ge=2, le=1024, description="Final grasp-image size (final_width 32).")

    @model_validator(mode="after")
    def _sizes(self) -> PatchSpec:
        if self.final_px > self.crop_px:
            raise ValueError(f"final_px ({self.final_px}) must not exceed crop_px ({self.crop_px})")
        return self


class NoiseSpec(SpecSection):
    """Depth noise as Dex-Net applies it at training time (gqcnn trainer _distort)."""

    at_generation: StrictBool = Field(
        False,
        description="Also corrupt the stored images. Dex-Net stored clean renders and added noise in training.",
    )
    gamma_shape: StrictFloat = Field(1000.0, gt=0.0, description="Multiplicative Gamma shape (gamma_shape 1000).")
    gamma_scale: StrictFloat = Field(0.001, gt=0.0, description="Multiplicative Gamma scale (1/gamma_shape): mean 1.")
    gp_rate: Probability = Field(0.5, description="Probability an image gets correlated noise (0.5).")
    gp_sigma_m: Sigma = Field(0.005, description="Correlated-noise std, metres (0.005).")
    gp_scaling_factor: StrictInt = Field(4, ge=1, le=64, description="Noise grid is final_px / this, upsampled (4.0).")
    gp_kind: Literal["grid", "kernel"] = Field(
        "grid",
        description="grid: the trainer's bicubic-upsampled 8×8 grid; kernel: the paper's Gaussian process with "
        "bandwidth gp_bandwidth_px.",
    )
    gp_bandwidth_px: StrictFloat = Field(math.sqrt(2.0), gt=0.0, description="GP kernel bandwidth ℓ (SUP: √2 px).")
    symmetrize: StrictBool = Field(
        True, description="Random 180° rotation and flips at training time (symmetrize 1); never at generation."
    )


class StorageSpec(SpecSection):
    """Shard storage."""

    format: Literal["zarr", "hdf5"] = Field("zarr", description="Shard format: Zarr v3 groups or HDF5 files.")
    uri: str = Field(
        "out/{name}",
        min_length=1,
        description="Output location: a local path or an fsspec URL; '{name}' becomes the job name. "
        "`factory run --out` overrides it.",
    )
    compression: Literal["zstd", "gzip", "lzf", "none"] | None = Field(
        None,
        description="Chunk compression; null picks the format's fast default: zstd for Zarr, lzf for HDF5 "
        "(HDF5 has no built-in zstd; zarr has no lzf).",
    )
    compression_level: StrictInt = Field(
        3, ge=0, le=22, description="Compression level (zstd 1–22, gzip 0–9; lzf: unused)."
    )
    datapoints_per_chunk: StrictInt = Field(
        1000, ge=1, le=1_000_000, description="Datapoints per chunk (tensors.datapoints_per_file 1000)."
    )

    @model_validator(mode="after")
    def _codec(self) -> StorageSpec:
        allowed = {"zarr": ("zstd", "gzip", "none"), "hdf5": ("gzip", "lzf", "none")}[self.format]
        if self.compression is not None and self.compression not in allowed:
            raise ValueError(
                f"compression {self.compression!r} is not available for {self.format} shards; "
                f"use one of {', '.join(allowed)}"
            )
        if self.codec == "gzip" and self.compression_level > 9:
            raise ValueError(f"compression_level {self.compression_level} is out of gzip's range 0–9")
        return self

    @property
    def codec(self) -> str:
        """The compression in force: the named one, or the format's default."""
        if self.compression is not None:
            return self.compression
        return "zstd" if self.format == "zarr" else "lzf"


class SchedulerSpec(SpecSection):
    """Where and how tasks run. None of these fields changes the generated arrays."""

    address: str | None = Field(
        None,
        pattern=r"^(auto|ray://[^\s/:]+:\d{1,5}|[^\s/:]+:\d{1,5})$",
        description="null: start a local Ray in-process; 'auto', 'ray://host:10001' or 'host:port' joins a cluster.",
    )
    num_cpus: StrictInt | None = Field(None, ge=1, le=100_000, description="CPUs of the local Ray; null uses all.")
    cpus_per_task: StrictFloat = Field(1.0, gt=0.0, le=1024.0, description="CPUs reserved by each task.")
    memory_per_task_mb: StrictInt = Field(1500, ge=64, description="Memory reserved by each task (scheduling only).")
    max_retries: StrictInt = Field(
        3,
        ge=0,
        le=100,
        description="Retries of a task by the driver after a worker or node death, a timeout or a transient error "
        "(3, as Ray's default); every attempt is counted in the ledger and the shard manifest.",
    )
    shard_timeout_s: StrictFloat | None = Field(
        1800.0,
        gt=0.0,
        description="A task running longer than this since it started is cancelled and retried; null: no limit.",
    )
    max_in_flight: StrictInt | None = Field(None, ge=1, description="Tasks submitted at once; null: 2 × cluster CPUs.")
    worker_max_calls: StrictInt = Field(50, ge=1, description="Recycle a worker process after this many tasks.")


# The job formats whose config hash this factory computes, the one new jobs use, and the settings format 2 leaves
# out of the hash: recorded for provenance, but no array depends on them (the facet-plane ε needs no QP tolerance
# or regulariser, and Ferrari-Canny is a unit-force quality).
CONFIG_HASH_FORMATS = (1, 2)
CONFIG_HASH_FORMAT = 2
UNUSED_BY_THE_ARRAYS = (
    ("quality", "wrench_norm_thresh"),
    ("quality", "wrench_regularizer"),
    ("gripper", "force_limit_n"),
)
#: Fields added after jobs were made, with the value that gives the arrays made before them: at that value
#: they are left out of the config hash, so earlier outputs keep their hashes, shard ids and versions, and a
#: recorded spec without them means that value (:func:`parse_recorded_spec`), whatever today's default is.
ADDED_WITH_EARLIER_BEHAVIOUR: tuple[tuple[str, str, Any], ...] = (
    ("grasps", "contact_model", "mesh"),
    ("grasps", "sampler", "factory"),
    ("gripper", "finger_hulls", []),
    ("gripper", "palm_hulls", []),
    ("gripper", "opposite_finger", "mirrored"),
    ("quality", "object_perturbation", "rigid"),
    ("quality", "obj_prealloc_samples", 0),
)


class JobSpec(SpecSection):
    """One dataset-generation job."""

    name: str = Field(
        ...,
        pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$",
        description="Job name: letters, digits, '.', '_' and '-', at most 64 characters.",
    )
    seed: StrictInt = Field(..., ge=0, le=2**63 - 1, description="Job seed; every random draw derives from it.")
    description: str = Field("", max_length=10_000, description="Free text recorded with the dataset.")
    license: str | None = Field(
        None,
        pattern=r"^[A-Za-z0-9][A-Za-z0-9.+-]{0,63}$",
        description="The license of the generated dataset, an SPDX identifier (e.g. CC-BY-4.0), written into the "
        "dataset card's front matter; null: 'unknown' (our choice: the factory does not choose one for you). Not "
        "in the config hash.",
    )
    objects: ObjectsSpec = ObjectsSpec()
    stable_poses: StablePosesSpec = StablePosesSpec()
    gripper: GripperSpec = GripperSpec()
    grasps: GraspSamplingSpec = GraspSamplingSpec()
    collision: CollisionSpec = CollisionSpec()
    quality: QualitySpec = QualitySpec()
    camera: CameraSpec = CameraSpec()
    render: RenderSpec = RenderSpec()
    patch: PatchSpec = PatchSpec()
    noise: NoiseSpec = NoiseSpec()
    storage: StorageSpec = StorageSpec()
    scheduler: SchedulerSpec = SchedulerSpec()

    @model_validator(mode="after")
    def _cross_section(self) -> JobSpec:
        o = self.objects
        if o.source == "directory" and not o.path:
            raise ValueError("objects.path is required when objects.source is 'directory'")
        if o.source != "directory" and o.path:
            raise ValueError(f"objects.path is only used with objects.source 'directory' (source is '{o.source}')")
        if o.families is not None and o.source != "procedural":
            raise ValueError("objects.families applies only to objects.source 'procedural'")
        if self.patch.crop_px > min(self.camera.width_px, self.camera.height_px):
            raise ValueError(
                f"patch.crop_px ({self.patch.crop_px}) is larger than the image "
                f"({self.camera.width_px} × {self.camera.height_px} px)"
            )
        if self.patch.final_px % self.noise.gp_scaling_factor:
            raise ValueError(
                f"patch.final_px ({self.patch.final_px}) must be a multiple of noise.gp_scaling_factor "
                f"({self.noise.gp_scaling_factor})"
            )
        return self

    # -- derived values -------------------------------------------------------------------------

    def output_uri(self) -> str:
        """The storage URI with '{name}' filled in."""
        return self.storage.uri.replace("{name}", self.name)

    def data_config(self, format_version: int = CONFIG_HASH_FORMAT) -> dict[str, Any]:
        """The part of the config that determines the generated arrays: everything but the job's name and
        description, where and how it runs (scheduler) and stores (storage), and the noise model unless it is
        applied at generation.

        ``format_version`` is the job format the hash is for (job.json's ``format_version``): format 1 (jobs
        written before it existed) also kept the recorded-but-unused settings :data:`UNUSED_BY_THE_ARRAYS`, so its
        outputs keep the hashes, shard ids and dataset versions they were made with.
        """
        if format_version not in CONFIG_HASH_FORMATS:
            raise ValueError(f"unknown job format_version {format_version!r}; this factory reads {CONFIG_HASH_FORMATS}")
        data = self.model_dump(mode="json")
        del data["scheduler"], data["description"], data["storage"], data["name"], data["license"]
        if not self.noise.at_generation:
            del data["noise"]  # then a training-time setting: it changes no stored array
        if format_version >= 2:
            for section, name in UNUSED_BY_THE_ARRAYS:
                del data[section][name]
        for section, name, earlier in ADDED_WITH_EARLIER_BEHAVIOUR:
            if data[section][name] == earlier:
                del data[section][name]
        return data

    def config_hash(self, format_version: int = CONFIG_HASH_FORMAT) -> str:
        """sha256 of the canonical JSON of :meth:`data_config`: equal hashes mean identical arrays."""
        return sha256_hex(canonical_json(self.data_config(format_version)))


def parse_spec(data: Any, source: str = "<spec>") -> JobSpec:
    """Validate an already-parsed mapping into a :class:`JobSpec`; raise :class:`SpecError`."""
    if not isinstance(data, dict):
        raise SpecError(source, [f"(top level): expected a mapping of sections, got {type(data).__name__}"])
    try:
        return JobSpec.model_validate(data)
    except ValidationError as exc:
        raise SpecError(source, describe_errors(exc, JobSpec)) from None


def parse_recorded_spec(data: Any, source: str) -> JobSpec:
    """:func:`parse_spec` for a spec a job or dataset recorded (job.json, dataset.json, a shard manifest): a field
    of :data:`ADDED_WITH_EARLIER_BEHAVIOUR` that the record does not hold was written before the field existed,
    so it means the behaviour the arrays were made with, not today's default."""
    if isinstance(data, dict):
        data = {k: recorded_section(k, v) for k, v in data.items()}
    return parse_spec(data, source)


def recorded_section(section: str, data: Any) -> Any:
    """A copy of one recorded spec section (e.g. the gripper of a train.json) with each field of
    :data:`ADDED_WITH_EARLIER_BEHAVIOUR` it does not hold at the value the arrays were made with; anything but a
    mapping as it is, for validation to refuse."""
    if not isinstance(data, dict):
        return data
    out = dict(data)
    for name_section, name, earlier in ADDED_WITH_EARLIER_BEHAVIOUR:
        if name_section == section:
            out.setdefault(name, earlier)
    return out


def load_spec(path: str | Path, overrides: Sequence[str] = ()) -> JobSpec:
    """Read and validate a YAML job spec with a safe loader, with ``overrides`` (:func:`apply_overrides`) set
    first; raise :class:`SpecError` on any fault."""
    source = f"{path} with --set {' '.join(overrides)}" if overrides else str(path)
    return parse_spec(apply_overrides(read_yaml(path), overrides, source), source)


def json_schema() -> dict[str, Any]:
    """The JSON Schema of a job spec."""
    return JobSpec.model_json_schema()
