"""Table alignment and approach collision checking of grasps in one stable pose (Dex-Net 2.0 stage 1, facts §1.3).

For each grasp and stable pose:

1. align: of ``approach_angle_samples`` approach angles θ in [0, 2π), keep the one whose approach x points most
   nearly down into the table (maximises x · −ẑ_table);
2. reject: a grasp is aligned only if ψ = arccos(|ẑ_table · x|) < ``max_approach_table_angle_deg``; unaligned
   grasps give no datapoints for this pose;
3. check: for each offset φ of ``num_approach_offset_samples`` evenly spaced over ±``max_approach_offset_deg``,
   rotate the approach angle to θ + φ and step the gripper back along −x from 0 to ``approach_dist_m`` in
   ``delta_approach_m`` steps; the grasp is collision-free if any φ gives a path that touches neither the object
   nor the table.

The table's top face lies at z = −``table_offset_m`` in the table frame, where the stable pose rests the object
on z = 0: the same as Dex-Net lifting the object by table_offset, so the gripper may dip 5 mm below the support
plane. Approach angles are measured in the object frame, as Dex-Net stores them: the table normal is taken in
object coordinates (row 2 of the stable-pose rotation) and ``grasp_frames(axes_obj, approach_angles)`` gives the
stored grasp's rotation.

The discrete path is checked exactly but not pose by pose. A box stepped back by s occupies the box shifted by
−s x; when the step δ is no longer than the box along x, consecutive poses overlap, so the union of all poses is
one box stretched over the path, and it collides exactly when some pose does. With the defaults (δ = 5 mm,
boxes several δ long) each φ costs one test per box instead of 21; a box shorter than δ keeps its separate
poses. A convex hull piece is swept the same way into one hull, that of its first and last poses;
the sweep holds every pose but also the space between them where the hull is not a prism along x, so a hit on
the sweep counts only when one of the hull's poses is hit too.

Object collision is python-fcl: the gripper's boxes and hulls (solid primitives), or a user's gripper mesh as a
BVH, against the object's BVH. fcl tests surfaces against solids and misses a piece wholly inside the mesh, so a
piece with a probe point inside the (watertight) object also counts (a box's centre; a hull's centroid, at
every pose for a hull too thin along x to join its poses; one vertex of each connected piece of a gripper
mesh): a piece partly inside crosses the surface and fcl finds it, so the probe is exact for the remaining
case. A gripper mesh is surfaces too, so an object wholly inside it would be missed as well; where the gripper
mesh is watertight, one object vertex is tested inside it. (A non-watertight gripper mesh cannot enclose
anything in that sense; the YuMi mesh is not watertight, and its pieces are thinner than the 4 cm objects are
in their smallest dimension.) A gripper mesh is checked step by
step along the path, since the union of its poses is not one mesh.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, fields

import fcl
import numpy as np
import trimesh
from scipy.spatial import ConvexHull

from factory.core.gripper_spec import GripperSpec
from factory.core.spec import CollisionSpec
from workers.grasps.gripper import grasp_frames, gripper_boxes, gripper_hulls

# Slack when counting approach steps, so 0.1 m / 0.005 m gives 21 poses despite rounding.
_STEP_SLACK = 1e-9


@dataclass(frozen=True)
class PoseCollision:
    """Alignment and collision results for n grasps in one stable pose. Arrays are read-only.

    Attributes
    ----------
    aligned : (n,) bool
        The best approach is within ``max_approach_table_angle_deg`` of the table normal.
    collision_free : (n,) bool
        Some approach offset φ gives a collision-free path; False wherever not aligned.
    approach_angles : (n,) float
        The aligned (φ = 0) approach angle θ in the object frame, radians: the grasp's stored pose.
    psi : (n,) float
        Angle between the aligned approach axis and the table normal, radians, in [0, π/2].
    T_table_grasp : (n, 4, 4) float
        Grasp poses in the table frame at the aligned approach angle: rotation columns are the grasp x, y, z
        axes, translation is the grasp centre, metres. Defined for every grasp; only aligned rows give datapoints.
    """

    aligned: np.ndarray
    collision_free: np.ndarray
    approach_angles: np.ndarray
    psi: np.ndarray
    T_table_grasp: np.ndarray

    def __post_init__(self) -> None:
        for field in fields(self):
            getattr(self, field.name).setflags(write=False)


@dataclass(frozen=True)
class _PathPieces:
    """The gripper over its whole approach path, as p pieces in the grasp frame (x = approach), metres.

    centers, half : (p, 3) each piece's axis-aligned bounds (the broad phase);
    objects : p fcl objects, whose geometry sits at ``offsets`` (p, 3) from the grasp origin;
    poses : for each piece, None where the piece is exactly the union of the path's poses, else an fcl object
        of one pose and the (k, 3) offsets of the poses the piece covers: a hit on the piece counts only when
        some pose is hit too;
    support : (q, 3) points including the lowest point of the path in any orientation (the table test);
    probes : (p, r, 3) points inside each piece (a piece wholly inside the object has them inside).
    """

    centers: np.ndarray
    half: np.ndarray
    objects: list[fcl.CollisionObject]
    offsets: np.ndarray
    poses: list[tuple[fcl.CollisionObject, np.ndarray] | None]
    support: np.ndarray
    probes: np.ndarray


def _chord_x(points: np.ndarray, inner: np.ndarray) -> float:
    """Length of the chord along x through ``inner`` (3,) of the hull of ``points`` (v, 3), metres."""
    equations = ConvexHull(points).equations  # (facets, 4): normal · p + offset ≤ 0 inside
    along, gap = equations[:, 0], -(equations[:, :3] @ inner + equations[:, 3])
    return float(np.min(gap[along > 0] / along[along > 0]) + np.min(gap[along < 0] / -along[along < 0]))


def _step_offsets(steps: np.ndarray) -> np.ndarray:
    """(k, 3) the gripper's displacement at each of the (k,) steps back along −x, metres."""
    return -steps[:, None] * np.array([1.0, 0.0, 0.0])


def _step(steps: np.ndarray) -> float:
    return float(steps[1] - steps[0]) if len(steps) > 1 else 0.0


def _convex(points: np.ndarray) -> fcl.Convex:
    """The hull of ``points`` (v, 3) as an fcl solid: its vertices and its triangles, wound outwards."""
    hull = ConvexHull(points)
    triangles = hull.simplices.copy()
    a, b, c = (hull.points[triangles[:, i]] for i in range(3))
    inward = np.einsum("ij,ij->i", np.cross(b - a, c - a), hull.equations[:, :3]) < 0
    triangles[inward] = triangles[inward][:, [0, 2, 1]]
    used, faces = np.unique(triangles, return_inverse=True)
    faces = faces.reshape(-1, 3)
    flat = np.hstack([np.full((len(faces), 1), 3), faces]).ravel()
    return fcl.Convex(np.ascontiguousarray(hull.points[used], dtype=np.float64), len(faces), flat)


@functools.lru_cache(maxsize=64)
def _swept_hull(points_bytes: bytes, steps_bytes: bytes) -> tuple[np.ndarray, fcl.Convex, fcl.Convex, np.ndarray]:
    """A hull piece over the approach path, from its points (v, 3) and the steps (k,) as float64 bytes: the
    sweep's points, the sweep and one pose as fcl solids, and its inside probes. Cached: every object of a job
    has the same gripper, and the solids are never changed (each checker wraps them in its own fcl objects)."""
    points = np.frombuffer(points_bytes, dtype=np.float64).reshape(-1, 3)
    steps = np.frombuffer(steps_bytes, dtype=np.float64)
    step_offsets = _step_offsets(steps)
    # The sweep is the hull of the first and last poses: convex, it holds every pose between.
    swept = np.concatenate([points + step_offsets[0], points + step_offsets[-1]])
    # A hull whose chord along x through its centroid spans a step joins its poses' centroids inside itself: a
    # pose wholly inside the object then leaves a pose crossing the surface, or the first pose's centroid
    # inside. A hull too thin for that is probed at every pose.
    centroid = points.mean(axis=0)
    probes = centroid[None] if _chord_x(points, centroid) >= _step(steps) else centroid + step_offsets
    swept.setflags(write=False)
    probes.setflags(write=False)
    return swept, _convex(swept), _convex(points), probes


def _solid_pieces(gripper: GripperSpec, steps: np.ndarray) -> _PathPieces:
    """The gripper's boxes, each stretched over the path where the step allows (:func:`_path_pieces`), and its
    hulls, each swept over the path as one hull (a superset of its poses) whose hits are confirmed pose by pose."""
    centers, half = _path_pieces(*gripper_boxes(gripper), steps)
    corners = np.array(np.meshgrid([-1.0, 1.0], [-1.0, 1.0], [-1.0, 1.0])).reshape(3, -1).T  # (8, 3)
    box_support = (centers[:, None, :] + corners[None] * half[:, None, :]).reshape(-1, 3)
    objects = [fcl.CollisionObject(fcl.Box(*(2.0 * h))) for h in half]
    offsets, probes, supports = list(centers), [c[None] for c in centers], [box_support]
    poses: list[tuple[fcl.CollisionObject, np.ndarray] | None] = [None] * len(centers)
    bounds_centers, bounds_half = list(centers), list(half)
    step_offsets = _step_offsets(steps)
    for points in gripper_hulls(gripper):
        swept, sweep_solid, pose_solid, hull_probes = _swept_hull(points.tobytes(), steps.tobytes())
        objects.append(fcl.CollisionObject(sweep_solid))
        poses.append((fcl.CollisionObject(pose_solid), step_offsets))
        offsets.append(np.zeros(3))
        probes.append(hull_probes)
        supports.append(swept)
        low, high = swept.min(axis=0), swept.max(axis=0)
        bounds_centers.append((low + high) / 2.0)
        bounds_half.append((high - low) / 2.0)
    width = max(len(p) for p in probes)  # pad with repeats: every piece gets the same number of probes
    return _PathPieces(
        centers=np.array(bounds_centers).reshape(-1, 3),
        half=np.array(bounds_half).reshape(-1, 3),
        objects=objects,
        offsets=np.array(offsets).reshape(-1, 3),
        poses=poses,
        support=np.concatenate(supports),
        probes=np.array([np.concatenate([p, np.repeat(p[:1], width - len(p), axis=0)]) for p in probes]),
    )


def _bvh(vertices: np.ndarray, faces: np.ndarray) -> fcl.BVHModel:
    model = fcl.BVHModel()
    model.beginModel(len(vertices), len(faces))
    model.addSubModel(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64))
    model.endModel()
    return model


def _mesh_pieces(gripper_mesh: trimesh.Trimesh, steps: np.ndarray) -> _PathPieces:
    """A gripper mesh at every step back along −x: one BVH, one fcl object per step."""
    model = _bvh(gripper_mesh.vertices, gripper_mesh.faces)
    offsets = _step_offsets(steps)
    low, high = gripper_mesh.bounds
    hull = gripper_mesh.convex_hull.vertices
    # The lowest point moves linearly with the step, so the path's lowest is at its first or last step.
    support = np.concatenate([hull + offsets[0], hull + offsets[-1]])
    # One vertex of each connected piece (fingers, palm) stands for it in the inside test.
    pieces = gripper_mesh.split(only_watertight=False)
    probes = np.array([piece.vertices[0] for piece in pieces]) if len(pieces) else gripper_mesh.vertices[:1]
    return _PathPieces(
        centers=(low + high) / 2.0 + offsets,
        half=np.tile((high - low) / 2.0, (len(steps), 1)),
        objects=[fcl.CollisionObject(model) for _ in steps],
        offsets=offsets,
        poses=[None] * len(steps),
        support=support,
        probes=probes[None] + offsets[:, None, :],
    )


class GraspCollisionChecker:
    """Checks grasps on one object in any of its stable poses; build it once per object.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The prepared object in its object frame, metres; must be watertight (the inside test counts crossings).
    gripper : GripperSpec
        Gripper geometry; it approaches fully open (``max_width_m``).
    collision : CollisionSpec
        Alignment and approach-path settings.
    gripper_mesh : trimesh.Trimesh, optional
        The gripper's collision mesh in the grasp frame at full opening, metres (the factory loads it from
        ``gripper.collision_mesh``); when given it replaces the boxes and hulls.
    """

    def __init__(
        self,
        mesh: trimesh.Trimesh,
        gripper: GripperSpec,
        collision: CollisionSpec,
        gripper_mesh: trimesh.Trimesh | None = None,
    ) -> None:
        if not mesh.is_watertight:
            raise ValueError("the collision mesh must be watertight: the inside test relies on a closed surface")
        self._collision = collision
        self._object = fcl.CollisionObject(_bvh(mesh.vertices, mesh.faces), fcl.Transform())
        self._rays = mesh.ray
        self._bounds = np.array(mesh.bounds, dtype=np.float64)
        self._object_probe = np.asarray(mesh.vertices[0], dtype=np.float64)

        steps = _approach_steps(collision)
        self._steps = steps
        self._pieces = _solid_pieces(gripper, steps) if gripper_mesh is None else _mesh_pieces(gripper_mesh, steps)
        self._gripper_solid = gripper_mesh if gripper_mesh is not None and gripper_mesh.is_watertight else None
        self._request = fcl.CollisionRequest()

        k = collision.approach_angle_samples
        self._angle_samples = 2.0 * np.pi * np.arange(k) / k
        self._offsets = _approach_offsets(collision)
        self._max_psi = np.radians(collision.max_approach_table_angle_deg)

    def check(self, T_table_obj: np.ndarray, centers: np.ndarray, axes: np.ndarray) -> PoseCollision:
        """Align and collision-check grasps with the object in one stable pose.

        Parameters
        ----------
        T_table_obj : (4, 4) float
            Rigid transform placing the object in the table frame (table normal +z, object resting on z = 0),
            metres; e.g. a transform from ``trimesh.poses.compute_stable_poses``.
        centers : (n, 3) float
            Grasp centres in the object frame, metres.
        axes : (n, 3) float
            Jaw axes in the object frame (normalised here).

        Returns
        -------
        PoseCollision
        """
        T = np.asarray(T_table_obj, dtype=np.float64)
        centers = np.asarray(centers, dtype=np.float64)
        axes = np.asarray(axes, dtype=np.float64)
        if T.shape != (4, 4) or centers.ndim != 2 or centers.shape[1] != 3 or axes.shape != centers.shape:
            raise ValueError(
                f"T_table_obj must be (4, 4) and centers, axes (n, 3); got {T.shape}, {centers.shape}, {axes.shape}"
            )
        n = len(centers)
        angles, aligned, psi = self.align(T, axes)
        collision_free = np.zeros(n, dtype=bool)
        collision_free[aligned] = self._path_free(T, centers[aligned], axes[aligned], angles[aligned])

        T_obj_grasp = np.tile(np.eye(4), (n, 1, 1))
        T_obj_grasp[:, :3, :3] = grasp_frames(axes, angles)
        T_obj_grasp[:, :3, 3] = centers
        return PoseCollision(aligned, collision_free, angles, psi, T @ T_obj_grasp)

    def align(self, T_table_obj: np.ndarray, axes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Table alignment of n jaw axes (n, 3) in the object frame, with the object placed by T_table_obj (4, 4).

        Returns the best sampled approach angle (n,), radians; whether its ψ is within
        ``max_approach_table_angle_deg`` (n,) bool; and ψ (n,), radians: steps 1 and 2 of the module docstring.
        """
        normal = np.asarray(T_table_obj, dtype=np.float64)[2, :3]
        unrotated = grasp_frames(axes, np.zeros(len(axes)))
        x0_up = unrotated[:, :, 0] @ normal
        z0_up = unrotated[:, :, 2] @ normal
        # x(θ) = cos θ x0 − sin θ z0, so x(θ) · −n over all samples is (n, k)
        down = np.sin(self._angle_samples) * z0_up[:, None] - np.cos(self._angle_samples) * x0_up[:, None]
        best = np.argmax(down, axis=1)
        best_down = down[np.arange(len(axes)), best]
        psi = np.arccos(np.clip(np.abs(best_down), 0.0, 1.0))
        return self._angle_samples[best], psi < self._max_psi, psi

    def _path_free(self, T: np.ndarray, centers: np.ndarray, axes: np.ndarray, angles: np.ndarray) -> np.ndarray:
        """(m,) bool: some approach offset gives a clear path, for m aligned grasps in object coordinates."""
        m, f, P = len(centers), len(self._offsets), self._pieces
        rotations = grasp_frames(np.repeat(axes, f, axis=0), (angles[:, None] + self._offsets).ravel())
        rotations = rotations.reshape(m, f, 3, 3)
        # (m, f, p, 3) piece centres in the object frame
        piece_centers = centers[:, None, None, :] + np.einsum("mfij,pj->mfpi", rotations, P.centers)

        # Table: the path's lowest point, from its support points, against the table top.
        normal, height = T[2, :3], T[2, 3]
        up = np.einsum("i,mfij->mfj", normal, rotations)  # the table normal in each grasp frame
        lowest = (centers @ normal + height)[:, None] + np.min(np.einsum("mfj,qj->mfq", up, P.support), axis=2)
        on_table = lowest < -self._collision.table_offset_m

        # Broad phase: object-frame AABB of each piece against the object's; skip paths already on the table.
        reach = np.einsum("mfij,pj->mfpi", np.abs(rotations), P.half)
        low, high = self._bounds
        near = np.all((piece_centers + reach >= low) & (piece_centers - reach <= high), axis=3)
        near &= ~on_table[:, :, None]

        inside = np.zeros_like(near)
        if near.any():
            g, o, p = np.nonzero(near)  # only the pieces near the object: the probes of the rest cannot be inside
            probes = centers[g, None, :] + np.einsum("nij,nrj->nri", rotations[g, o], P.probes[p])
            r = P.probes.shape[1]
            inside[near] = self._rays.contains_points(probes.reshape(-1, 3)).reshape(-1, r).any(axis=1)
        blocked = on_table | inside.any(axis=2) | self._object_inside_gripper(centers, rotations)

        free = np.zeros(m, dtype=bool)
        for gi in range(m):
            for oi in range(f):
                if not blocked[gi, oi] and not self._touches_surface(rotations[gi, oi], centers[gi], near[gi, oi]):
                    free[gi] = True
                    break
        return free

    def _object_inside_gripper(self, centers: np.ndarray, rotations: np.ndarray) -> np.ndarray:
        """(m, f) bool: an object vertex lies inside a watertight gripper mesh at some step of the path."""
        if self._gripper_solid is None:
            return np.zeros(rotations.shape[:2], dtype=bool)
        # The object vertex in each grasp frame, then relative to the gripper as it steps back along −x.
        local = np.einsum("mfji,mj->mfi", rotations, self._object_probe - centers)
        points = local[:, :, None, :] + self._steps[:, None] * np.array([1.0, 0.0, 0.0])
        inside = self._gripper_solid.contains(points.reshape(-1, 3)).reshape(points.shape[:3])
        return np.any(inside, axis=2)

    def _touches_surface(self, rotation: np.ndarray, center: np.ndarray, near: np.ndarray) -> bool:
        """fcl test of the path pieces marked ``near`` (p,) for one grasp centre (3,) and rotation (3, 3), metres."""
        for p in np.flatnonzero(near):
            if self._hits(self._pieces.objects[p], rotation, center + rotation @ self._pieces.offsets[p]):
                poses = self._pieces.poses[p]
                if poses is None:
                    return True
                piece, offsets = poses
                if any(self._hits(piece, rotation, center + rotation @ offset) for offset in offsets):
                    return True
        return False

    def _hits(self, piece: fcl.CollisionObject, rotation: np.ndarray, position: np.ndarray) -> bool:
        """fcl: does ``piece``, turned by rotation (3, 3) and moved to position (3,) in the object frame, touch
        the object?"""
        piece.setTransform(fcl.Transform(rotation, position))
        return bool(fcl.collide(piece, self._object, self._request, fcl.CollisionResult()))


def _approach_steps(collision: CollisionSpec) -> np.ndarray:
    """(k,) distances the gripper steps back, metres: 0, δ, 2δ, … up to approach_dist_m."""
    count = int(np.floor(collision.approach_dist_m / collision.delta_approach_m + _STEP_SLACK)) + 1
    return collision.delta_approach_m * np.arange(count)


def _approach_offsets(collision: CollisionSpec) -> np.ndarray:
    """(f,) approach-angle offsets φ, radians, evenly spaced over ±max; a single sample is φ = 0."""
    if collision.num_approach_offset_samples == 1:
        return np.zeros(1)
    limit = np.radians(collision.max_approach_offset_deg)
    return np.linspace(-limit, limit, collision.num_approach_offset_samples)


def _path_pieces(centers: np.ndarray, half_extents: np.ndarray, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Boxes whose union is each gripper box at every step back along −x.

    Parameters
    ----------
    centers, half_extents : (b, 3) float
        Gripper boxes in the grasp frame, metres (x = approach).
    steps : (k,) float
        Evenly spaced distances stepped back along −x, metres, starting at 0.

    Returns
    -------
    centers, half_extents : (p, 3) float
        One box stretched over the path for each box at least as long along x as the step, else one box per step.
    """
    reach, step = steps[-1], _step(steps)
    back = np.array([1.0, 0.0, 0.0])
    piece_centers, piece_half = [], []
    for center, half in zip(centers, half_extents, strict=True):
        if 2.0 * half[0] >= step:
            piece_centers.append(center - back * reach / 2.0)
            piece_half.append(half + back * reach / 2.0)
        else:
            piece_centers.extend(center - back * s for s in steps)
            piece_half.extend(half for _ in steps)
    return np.array(piece_centers).reshape(-1, 3), np.array(piece_half).reshape(-1, 3)
