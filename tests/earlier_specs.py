"""Spec sections as jobs made before later fields wrote them, for tests of outputs those jobs left behind."""

from __future__ import annotations

from typing import Any


def _box(x: tuple[float, float], y: tuple[float, float], z: tuple[float, float]) -> dict[str, Any]:
    return {"x_m": list(x), "y_m": list(y), "z_m": list(z)}


# The gripper before gripper.finger_hulls, palm_hulls and opposite_finger (commit a2f2a8b): yumi_metal_spline as
# four boxes per finger, the −y finger mirrored, and one palm box.
EARLIER_GRIPPER: dict[str, Any] = {
    "finger_boxes": [
        _box((-0.0182, 0.0122), (0.0256, 0.0380), (-0.011, 0.011)),
        _box((-0.0571, 0.0094), (0.0298, 0.0339), (-0.011, 0.011)),
        _box((-0.0709, -0.0182), (0.0339, 0.0372), (-0.011, 0.011)),
        _box((-0.0819, -0.0571), (0.0022, 0.0339), (-0.011, 0.011)),
    ],
    "palm_boxes": [_box((-0.1686, -0.0673), (-0.0452, 0.0452), (-0.0375, 0.0375))],
    "opposite_finger": "mirrored",
}

# The robust metric before quality.object_perturbation and obj_prealloc_samples: the object moved rigidly, with
# fresh draws for every grasp and sample.
EARLIER_QUALITY: dict[str, Any] = {"object_perturbation": "rigid", "obj_prealloc_samples": 0}
