"""The parallel-jaw gripper in its grasp frame: Dex-Net's frame convention and its collision pieces (boxes, hulls).

Grasp frame (Dex-Net 2.0 ``grasp.py`` ``unrotated_full_axis`` / ``rotated_full_axis``, facts §1.3 item 5):

- y is the jaw (grasp) axis, pointing from one finger to the other;
- the unrotated x0 is ``[y1, -y0, 0]`` normalised, or ``[1, 0, 0]`` when the jaw axis is parallel to z
  (the formula then has no direction); x0 is always perpendicular to y;
- z0 = x0 × y, so (x0, y, z0) is right-handed;
- the frame is then rotated about y by the approach angle θ, right-hand rule:
  x = cos θ x0 − sin θ z0, z = sin θ x0 + cos θ z0.

x is the approach direction: the gripper moves along +x towards the object, its fingertips point along +x,
and stepping the gripper back moves it along −x. The origin is the grasp centre, midway between the jaws.
"""

from __future__ import annotations

import numpy as np

from factory.core.gripper_spec import GripperSpec

# Below this |[y1, -y0]| the jaw axis is parallel to z to working precision: x0 falls back to [1, 0, 0].
_DEGENERATE_XY = 1e-12


def grasp_frames(axes: np.ndarray, approach_angles: np.ndarray) -> np.ndarray:
    """Rotation matrices of grasp frames from jaw axes and approach angles.

    Parameters
    ----------
    axes : (n, 3) float
        Jaw axes in the input frame; normalised here, so any non-zero length will do.
    approach_angles : (n,) float
        Rotation θ about the jaw axis, radians, right-hand rule, measured from the unrotated x0.

    Returns
    -------
    frames : (n, 3, 3) float
        Proper rotations whose columns are the grasp x (approach), y (jaw) and z axes in the input frame,
        i.e. ``R_input_grasp``.
    """
    y = np.asarray(axes, dtype=np.float64)
    theta = np.asarray(approach_angles, dtype=np.float64)
    if y.ndim != 2 or y.shape[1] != 3 or theta.shape != (len(y),):
        raise ValueError(f"axes must be (n, 3) and approach_angles (n,), got {y.shape} and {theta.shape}")
    length = np.linalg.norm(y, axis=1)
    if np.any(length == 0.0) or not np.all(np.isfinite(length)):
        raise ValueError("every jaw axis must be finite and non-zero")
    y = y / length[:, None]

    x0 = np.stack([y[:, 1], -y[:, 0], np.zeros(len(y))], axis=1)
    xy_length = np.linalg.norm(x0, axis=1)
    degenerate = xy_length < _DEGENERATE_XY
    x0 = np.where(degenerate[:, None], np.array([1.0, 0.0, 0.0]), x0 / np.where(degenerate, 1.0, xy_length)[:, None])
    z0 = np.cross(x0, y)

    cos, sin = np.cos(theta)[:, None], np.sin(theta)[:, None]
    x = cos * x0 - sin * z0
    z = sin * x0 + cos * z0
    return np.stack([x, y, z], axis=2)


def _opposite(spec: GripperSpec) -> np.ndarray:
    """(3,) the sign flip that takes the +y finger's points to the −y finger's (``spec.opposite_finger``)."""
    return np.array([1.0, -1.0, -1.0]) if spec.opposite_finger == "turned" else np.array([1.0, -1.0, 1.0])


def _checked_width(spec: GripperSpec, width_m: float | None) -> float:
    width = spec.max_width_m if width_m is None else float(width_m)
    if not spec.min_width_m <= width <= spec.max_width_m:
        raise ValueError(f"width_m {width} is outside the gripper's range [{spec.min_width_m}, {spec.max_width_m}]")
    return width


def gripper_boxes(spec: GripperSpec, width_m: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The gripper's collision boxes, axis-aligned with the grasp frame, at opening ``width_m``.

    ``spec.finger_boxes`` are the +y finger's boxes at full opening; the −y finger's are their images under
    ``spec.opposite_finger`` (turned: (x, −y, −z); mirrored: (x, −y, z)). At opening w both fingers move
    (max_width − w)/2 towards the centre, so the contact faces stay w apart plus the fingers' own offset.
    ``spec.palm_boxes`` do not move.

    Parameters
    ----------
    spec : GripperSpec
        Gripper geometry, metres.
    width_m : float, optional
        Jaw opening w, metres, within [spec.min_width_m, spec.max_width_m]. Defaults to spec.max_width_m:
        the gripper approaches fully open.

    Returns
    -------
    centers : (b, 3) float
        Box centres in the grasp frame, metres, in the order: the +y finger's boxes, the −y finger's, the palm's.
    half_extents : (b, 3) float
        Box half sizes along grasp (x, y, z), metres, same order.
    """
    width = _checked_width(spec, width_m)
    boxes = [*spec.finger_boxes, *spec.palm_boxes]
    low, high = (np.array([[b.x_m[i], b.y_m[i], b.z_m[i]] for b in boxes]).reshape(-1, 3) for i in (0, 1))
    k = len(spec.finger_boxes)
    centers, half = (low + high) / 2.0, (high - low) / 2.0
    centers[:k, 1] -= (spec.max_width_m - width) / 2.0
    return np.concatenate([centers[:k], _opposite(spec) * centers[:k], centers[k:]]), np.concatenate(
        [half[:k], half[:k], half[k:]]
    )


def gripper_hulls(spec: GripperSpec, width_m: float | None = None) -> list[np.ndarray]:
    """The gripper's convex pieces at opening ``width_m``, as the points they are the hulls of.

    The fingers' hulls move and pair as :func:`gripper_boxes` describes; ``spec.palm_hulls`` do not move.

    Parameters
    ----------
    spec : GripperSpec
        Gripper geometry, metres.
    width_m : float, optional
        Jaw opening w, metres, within [spec.min_width_m, spec.max_width_m]; defaults to spec.max_width_m.

    Returns
    -------
    hulls : list of (v, 3) float
        Each piece's points in the grasp frame, metres, in the order: the +y finger's hulls, the −y finger's,
        the palm's.
    """
    shift = np.array([0.0, (spec.max_width_m - _checked_width(spec, width_m)) / 2.0, 0.0])
    plus = [np.array(h.vertices_m, dtype=np.float64) - shift for h in spec.finger_hulls]
    palm = [np.array(h.vertices_m, dtype=np.float64) for h in spec.palm_hulls]
    return [*plus, *(_opposite(spec) * points for points in plus), *palm]
