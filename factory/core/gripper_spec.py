"""The gripper section of a job spec: the parallel jaw's opening and depth, and the geometry that collision checks
use (boxes and convex hulls in the grasp frame, or a mesh), by default Dex-Net's ABB YuMi metal-spline gripper."""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import AfterValidator, Field, StrictFloat, model_validator

from factory.core import yumi_gripper
from factory.core.spec_types import NonNegativeLength, PositiveLength, SpecSection

GripperLength = Annotated[StrictFloat, Field(ge=-10.0, le=10.0, allow_inf_nan=False)]


def _proper_interval(value: tuple[float, float]) -> tuple[float, float]:
    if not value[0] < value[1]:
        raise ValueError(f"a box side must have low < high, got [{value[0]}, {value[1]}]")
    return value


BoxSide = Annotated[tuple[GripperLength, GripperLength], AfterValidator(_proper_interval)]


class GripperBox(SpecSection):
    """One box of the gripper's collision model, axis-aligned in the grasp frame at full opening, metres.

    Grasp frame: x is the approach (the fingertips point along +x), y the jaw axis, z the finger
    thickness; the origin is the grasp centre, midway between the jaws.
    """

    x_m: BoxSide = Field(description="Extent along the approach axis, metres.")
    y_m: BoxSide = Field(description="Extent along the jaw axis, metres.")
    z_m: BoxSide = Field(description="Extent along the thickness axis, metres.")


Point = tuple[GripperLength, GripperLength, GripperLength]


def _solid(points: tuple[Point, ...]) -> tuple[Point, ...]:
    centred = np.asarray(points, dtype=np.float64)
    centred = centred - centred.mean(axis=0)
    if np.linalg.matrix_rank(centred, tol=1e-9) < 3:
        raise ValueError("a hull's points must span a solid: they all lie on one plane or line")
    return points


class GripperHull(SpecSection):
    """One convex piece of the gripper's collision model, in the grasp frame at full opening, metres."""

    vertices_m: Annotated[tuple[Point, ...], AfterValidator(_solid)] = Field(
        min_length=4,
        max_length=512,
        description="Points whose convex hull is the piece, (x, y, z) in the grasp frame, metres; points inside "
        "the hull may be given and change nothing.",
    )


def _box(corners: tuple[tuple[float, float, float], tuple[float, float, float]]) -> GripperBox:
    low, high = corners
    return GripperBox(x_m=(low[0], high[0]), y_m=(low[1], high[1]), z_m=(low[2], high[2]))


# yumi_metal_spline's gripper.obj, measured piece by piece into boxes and hulls (factory/core/yumi_gripper.py).
YUMI_MAX_WIDTH_M = 0.05
YUMI_FINGER = tuple(_box(corners) for corners in yumi_gripper.FINGER_BOXES)
YUMI_FINGER_HULLS = tuple(GripperHull(vertices_m=points) for points in yumi_gripper.FINGER_HULLS)
YUMI_PALM_HULLS = tuple(GripperHull(vertices_m=points) for points in yumi_gripper.PALM_HULLS)


def _rigid_transform(value: tuple[tuple[float, ...], ...]) -> tuple[tuple[float, ...], ...]:
    T = np.asarray(value, dtype=np.float64)
    R = T[:3, :3]
    if not (np.allclose(T[3], [0, 0, 0, 1], atol=1e-9) and np.allclose(R @ R.T, np.eye(3), atol=1e-6)):
        raise ValueError("transform must be a rigid 4 × 4 matrix: an orthonormal rotation and last row [0, 0, 0, 1]")
    if np.linalg.det(R) < 0:
        raise ValueError("transform must be a proper rotation (determinant +1), not a reflection")
    return value


MatrixRow = tuple[GripperLength, GripperLength, GripperLength, GripperLength]
Transform4 = Annotated[tuple[MatrixRow, MatrixRow, MatrixRow, MatrixRow], AfterValidator(_rigid_transform)]
IDENTITY_4 = ((1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0), (0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0))


class GripperMeshSpec(SpecSection):
    """A user's gripper collision mesh, checked with fcl as a BVH instead of the boxes and hulls."""

    path: str = Field(
        min_length=1, description="Mesh file (OBJ, STL, PLY, OFF, GLB), relative to the working directory."
    )
    sha256: Annotated[str, Field(pattern=r"^[0-9a-f]{64}$")] = Field(
        description="sha256 of the file's bytes. It binds the spec, and so the dataset's config hash, to this exact "
        "mesh; a file that no longer matches is refused (`factory validate` names both hashes)."
    )
    unit_m: StrictFloat = Field(1.0, gt=0.0, le=1000.0, description="Metres per mesh unit (0.001 for millimetres).")
    transform: Transform4 = Field(
        IDENTITY_4,
        description="T_grasp_mesh: the rigid 4 × 4 transform taking mesh coordinates (after unit_m) into the grasp "
        "frame at full opening (x approach, fingertips towards +x; y jaw axis; origin the grasp centre). For a "
        "Dex-Net gripper folder it is T_grasp_gripper · T_mesh_gripper⁻¹.",
    )


class GripperSpec(SpecSection):
    """The parallel-jaw gripper: kinematics and collision geometry.

    The default collision model is yumi_metal_spline's, piece by piece as measured from Dex-Net's gripper.obj
    (``bench/peer/measure_gripper.py``): per finger three boxes (the root, an L whose cross-member is half the
    finger's thickness) and three convex hulls (the rounded tip pad and the segments behind it), and for the palm
    the hull of the housing and of the two plates of its nose, above and below the slot the fingers run in.
    A user gripper may instead bring its own mesh (``collision_mesh``).
    """

    name: str = Field("yumi_metal_spline", min_length=1, description="Gripper name recorded with every grasp.")
    min_width_m: NonNegativeLength = Field(0.0, description="Minimum opening (yumi_metal_spline min_width 0.0 m).")
    max_width_m: PositiveLength = Field(
        YUMI_MAX_WIDTH_M,
        description="Maximum opening (yumi_metal_spline max_width 0.05 m). Another value needs the gripper's own "
        "finger pieces or collision mesh: yumi_metal_spline's fingers are placed for its 0.05 m.",
    )
    finger_radius_m: PositiveLength = Field(
        0.01, description="Soft-finger contact radius (yumi_metal_spline finger_radius 0.01 m)."
    )
    force_limit_n: StrictFloat = Field(
        20.0,
        gt=0.0,
        description="Grip force limit (yumi_metal_spline force_limit 20 N); recorded: Ferrari–Canny ε is a unit-force "
        "quality and does not use it, as in Dex-Net's robust_ferrari_canny.",
    )
    finger_boxes: tuple[GripperBox, ...] = Field(
        YUMI_FINGER,
        max_length=64,
        description="The +y finger's boxes at full opening, grasp frame. Fingers move with the opening: at opening "
        "w each shifts (max_width − w)/2 towards the centre. The −y finger is the +y finger turned 180° about the "
        "approach axis (see opposite_finger). Default: yumi_metal_spline's finger root, three boxes. Giving "
        "finger_boxes without finger_hulls means no hulls (and the other way round).",
    )
    finger_hulls: tuple[GripperHull, ...] = Field(
        YUMI_FINGER_HULLS,
        max_length=64,
        description="The +y finger's convex pieces at full opening, grasp frame; they move and pair like "
        "finger_boxes. Default: yumi_metal_spline's tip pad (inner face at y 0.0256 m, x −0.0182 to 0.0121 m, "
        "2.2 cm thick, rounded at the tip) and the two segments between it and the root. Added after jobs were "
        "made: a recorded spec without it has none, as does a spec that gives finger_boxes only.",
    )
    palm_boxes: tuple[GripperBox, ...] = Field(
        (),
        max_length=64,
        description="Boxes that do not move with the opening (palm, base), grasp frame. Default: none, the palm "
        "is palm_hulls. Giving palm_boxes without palm_hulls means no hulls (and the other way round).",
    )
    palm_hulls: tuple[GripperHull, ...] = Field(
        YUMI_PALM_HULLS,
        max_length=64,
        description="Convex pieces that do not move with the opening, grasp frame. Default: yumi_metal_spline's "
        "housing from x −0.1686 m to −0.0764 m (±4.5 × ±3.75 cm, rounded) and its nose in front, to "
        "x −0.0673 m, above and below the fingers' slot. Added after jobs were made: a recorded spec without it "
        "has none, as does a spec that gives palm_boxes only.",
    )
    opposite_finger: Literal["turned", "mirrored"] = Field(
        "turned",
        description="How the −y finger is made from the +y finger's pieces: 'turned', 180° about the approach "
        "axis ((x, y, z) → (x, −y, −z)), as two identical fingers face each other (and as yumi_metal_spline's "
        "do: its roots' cross-members lie on opposite sides); 'mirrored', (x, y, z) → (x, −y, z). The two "
        "differ only for pieces that are not symmetric in z. Added after jobs were made: a recorded spec "
        "without it is 'mirrored'.",
    )
    collision_mesh: GripperMeshSpec | None = Field(
        None,
        description="Collision-check with this mesh (fcl BVH, at full opening) instead of the boxes and hulls; null "
        "uses them. Rendering and grasp images do not depend on the gripper's shape.",
    )

    @model_validator(mode="before")
    @classmethod
    def _pieces_pair(cls, data: object) -> object:
        """A finger's (or the palm's) boxes and hulls are one default: a spec that gives pieces of one kind only
        means those pieces, not YuMi's of the other kind added to its own. (Emptying one kind leaves the other.)"""
        if isinstance(data, dict):
            for boxes, hulls in (("finger_boxes", "finger_hulls"), ("palm_boxes", "palm_hulls")):
                for given, other in ((boxes, hulls), (hulls, boxes)):
                    if data.get(given) and other not in data:
                        data = {**data, other: ()}
        return data

    @model_validator(mode="after")
    def _widths(self) -> GripperSpec:
        if self.min_width_m >= self.max_width_m:
            raise ValueError(f"min_width_m ({self.min_width_m}) must be smaller than max_width_m ({self.max_width_m})")
        if not self.finger_boxes and not self.finger_hulls:
            raise ValueError("a finger needs at least one piece: finger_boxes and finger_hulls are both empty")
        yumi_fingers = self.finger_boxes == YUMI_FINGER and self.finger_hulls == YUMI_FINGER_HULLS
        if yumi_fingers and self.collision_mesh is None and self.max_width_m != YUMI_MAX_WIDTH_M:
            raise ValueError(
                f"max_width_m {self.max_width_m} with yumi_metal_spline's fingers, which are placed for its "
                f"{YUMI_MAX_WIDTH_M} m opening: give this gripper's own finger_boxes or finger_hulls (at its full "
                "opening), or its collision_mesh"
            )
        return self
