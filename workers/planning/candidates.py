"""The GQ-CNN's inputs for grasp candidates in a full depth image: the same grasp images as generation.

Generation cuts each datapoint's image with :func:`workers.images.patches.grasp_images` (translate the grasp centre
to the image centre, rotate by the grasp angle, crop ``patch.crop_px``, resize to ``patch.final_px``), and the
GQ-CNN's pose input is the grasp depth (``hand_poses`` column 2). Candidates go through that very function, so the
network sees at planning time exactly the transform it was trained on. (gqcnn's ``GQCnnQualityFunction`` resizes the
whole image by final/crop first and then crops; its images differ from the training ones by resampling order only.)
"""

from __future__ import annotations

import numpy as np

from factory.core.spec import PatchSpec
from workers.images.patches import grasp_images


def candidate_inputs(
    depth: np.ndarray, center_rc: np.ndarray, angle: np.ndarray, grasp_depth: np.ndarray, patch: PatchSpec
) -> tuple[np.ndarray, np.ndarray]:
    """Grasp images and pose inputs of n candidates in one depth image.

    Parameters
    ----------
    depth : (H, W) float, metres.
    center_rc : (n, 2) int, grasp centres (row, column), inside the image.
    angle : (n,) float, jaw-axis angles, radians (from +column towards +row).
    grasp_depth : (n,) float, camera-frame depth of each grasp centre, metres.
    patch : crop and final sizes, pixels (the job's ``patch``).

    Returns
    -------
    images : (n, 1, S, S) float32, metres, S = ``patch.final_px`` (channels first, as the reader hands them out).
    poses : (n, 1) float32, the grasp depths, metres.
    """
    depth = np.asarray(depth, dtype=np.float32)
    # The mask half of grasp_images is not a network input; an empty mask costs one small gather.
    images, _ = grasp_images(depth, np.zeros(depth.shape, dtype=bool), center_rc, angle, patch.crop_px, patch.final_px)
    poses = np.asarray(grasp_depth, dtype=np.float32).reshape(-1, 1)
    return np.ascontiguousarray(images.transpose(0, 3, 1, 2)), poses
