"""Datapoints of one (object, stable pose): camera samples → depth renders → projected grasps → grasp images.

The arrays follow Dex-Net 2.0's tensor fields (dexnet2-facts.md §5.2) and add what the original left empty:
each datapoint's camera intrinsics and pose. Rows are in generation order: image-major, then grasp.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from factory.core.spec import JobSpec
from workers.grasps.analysis import ObjectGrasps
from workers.images.camera import Cameras, sample_cameras
from workers.images.noise import apply_noise
from workers.images.patches import crop_window, grasp_images
from workers.images.projection import project_grasps
from workers.images.rendering import DepthRenderer


def field_specs(final_px: int) -> dict[str, tuple[str, tuple[int, ...]]]:
    """name → (dtype, per-datapoint shape) of every array of a datapoint record with final_px grasp images."""
    image = (final_px, final_px, 1)
    scalar: tuple[int, ...] = ()
    return {
        "depth_ims_tf_table": ("float32", image),
        "obj_masks": ("uint8", image),
        "hand_poses": ("float32", (7,)),
        "robust_ferrari_canny": ("float32", scalar),
        "ferrari_canny": ("float32", scalar),
        "force_closure": ("float32", scalar),
        "collision_free": ("uint32", scalar),
        "obj_labels": ("uint32", scalar),
        "pose_labels": ("uint32", scalar),
        "image_labels": ("uint32", scalar),
        "grasp_ids": ("uint32", scalar),
        "camera_intrs": ("float32", (4,)),
        "camera_poses": ("float32", (7,)),
    }


@dataclass(frozen=True)
class PoseDatapoints:
    """All datapoints of one stable pose of one object.

    arrays : field name → (N, ...) array, fields and dtypes as :func:`field_specs`.
    cameras : the sampled cameras, one per rendered image.
    renders_depth : (images, H, W) float32 scene depth, only when asked for (previews).
    """

    arrays: dict[str, np.ndarray]
    cameras: Cameras
    renders_depth: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.arrays["hand_poses"])


def _camera_pose_rows(cameras: Cameras) -> np.ndarray:
    """(k, 7) float32 camera poses in the table frame: translation (m) then quaternion (w, x, y, z)."""
    T = cameras.T_table_camera
    xyzw = Rotation.from_matrix(T[:, :3, :3]).as_quat()
    return np.concatenate([T[:, :3, 3], xyzw[:, [3, 0, 1, 2]]], axis=1).astype(np.float32)


def pose_datapoints(
    analysis: ObjectGrasps,
    pose_index: int,
    object_label: int,
    spec: JobSpec,
    renderer: DepthRenderer,
    rng: np.random.Generator,
    keep_renders: bool = False,
) -> PoseDatapoints:
    """Render ``spec.camera.images_per_stable_pose`` views of the object in one stable pose and cut a grasp
    image for every aligned grasp whose centre falls in the view.

    ``renderer`` must already hold the object (``set_object`` with this pose's transform). ``rng`` is the
    shard's generator: cameras are drawn first, then (when ``spec.noise.at_generation``) the noise.
    Metric fields are multiplied by collision_free, as Dex-Net stores them.
    """
    cameras = sample_cameras(spec.camera, spec.camera.images_per_stable_pose, rng)
    collision = analysis.per_pose[pose_index]
    aligned = np.flatnonzero(collision.aligned)
    T_grasps = collision.T_table_grasp[aligned]
    free = collision.collision_free[aligned]
    camera_rows = _camera_pose_rows(cameras)
    specs = field_specs(spec.patch.final_px)
    parts: dict[str, list[np.ndarray]] = {k: [] for k in specs}
    renders = []
    crop_px, final_px = spec.patch.crop_px, spec.patch.final_px
    for image_index in range(len(cameras)):
        camera = cameras[image_index]
        seen = project_grasps(T_grasps, camera, spec.gripper.max_width_m)
        keep = np.flatnonzero(seen.in_image)
        centers = seen.center_rc[keep]
        if keep_renders or len(keep):
            # Only the block the crops read comes out of the render (the object is rendered in its whole
            # footprint either way), unless the whole frame is kept.
            h, w = camera.height_px, camera.width_px
            window = (slice(0, h), slice(0, w)) if keep_renders else crop_window(centers, crop_px, h, w)
            images = renderer.render(camera, window)
            origin = (window[0].start, window[1].start)
            depth_ims, masks = grasp_images(
                images.depth, images.mask, centers, seen.angle[keep], crop_px, final_px, origin
            )
            if keep_renders:
                renders.append(images.depth)
        else:  # no grasp in view: nothing to render or cut
            depth_ims = np.zeros((0, final_px, final_px, 1), dtype=np.float32)
            masks = np.zeros((0, final_px, final_px, 1), dtype=np.uint8)
        grasp = aligned[keep]
        cf = free[keep].astype(np.float32)
        K = camera.K
        m = len(keep)
        parts["depth_ims_tf_table"].append(depth_ims)
        parts["obj_masks"].append(masks)
        parts["hand_poses"].append(seen.hand_poses(K)[keep])
        parts["robust_ferrari_canny"].append(cf * analysis.robust_ferrari_canny[grasp].astype(np.float32))
        parts["ferrari_canny"].append(cf * analysis.ferrari_canny[grasp].astype(np.float32))
        parts["force_closure"].append(cf * analysis.force_closure[grasp].astype(np.float32))
        parts["collision_free"].append(free[keep].astype(np.uint32))
        parts["obj_labels"].append(np.full(m, object_label, dtype=np.uint32))
        parts["pose_labels"].append(np.full(m, pose_index, dtype=np.uint32))
        parts["image_labels"].append(np.full(m, image_index, dtype=np.uint32))
        parts["grasp_ids"].append(grasp.astype(np.uint32))
        intr = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]], dtype=np.float32)
        parts["camera_intrs"].append(np.tile(intr, (m, 1)))
        parts["camera_poses"].append(np.tile(camera_rows[image_index], (m, 1)))
    arrays = {
        k: (np.concatenate(v) if v else np.zeros((0, *specs[k][1]), dtype=specs[k][0])).astype(specs[k][0], copy=False)
        for k, v in parts.items()
    }
    if spec.noise.at_generation and len(arrays["depth_ims_tf_table"]):
        arrays["depth_ims_tf_table"] = apply_noise(arrays["depth_ims_tf_table"], spec.noise, rng)
    return PoseDatapoints(arrays=arrays, cameras=cameras, renders_depth=np.stack(renders) if keep_renders else None)
