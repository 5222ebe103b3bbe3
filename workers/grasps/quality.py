"""Grasp quality: the two-point force-closure test and Ferrari–Canny ε (L1), deterministic and robust.

Conventions follow Dex-Net's ``PointGraspMetrics3D`` (dexnet2-facts.md §3.2): friction cones around the
INWARD normal with the first tangent aligned to the object x axis; a contact whose jaw direction lies
outside its cone is rejected (ε = 0); cone forces and their torques about the centre of mass are scaled
by the normal force magnitude max(0, jaw · inward normal); soft-finger torsion columns
±π r² µ (magnitude · inward normal); torques are multiplied by ``torque_scaling`` so that forces (N) and
torques (N·m) are commensurate. ε is in the units of that scaled wrench space; Dex-Net labels a grasp
positive when its robust ε exceeds δ = 0.002.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.transform import Rotation

from workers.grasps.contacts import JawCloser, close_jaws

_X_AXIS = np.array([1.0, 0.0, 0.0])
# Hull facets closer to the origin than this count as passing through it (origin on the boundary: ε = 0).
_ON_BOUNDARY = 1e-12
# Qhull without pre-merging: on 3,000 perturbed two-contact wrench sets it matched the default options
# ("Qbb Qc Qz Qx Q12") to 1e-15 and ran 3.7× faster (0.34 vs 1.25 ms a hull in 6-D).
_QHULL_OPTIONS = "Q0"


@dataclass(frozen=True)
class WrenchModel:
    """How contacts become wrenches: friction-cone faces, soft-finger torsion (finger radius r, metres) and the
    torque scaling that makes torques (N·m) commensurate with forces (N)."""

    cone_faces: int = 8
    soft_fingers: bool = True
    finger_radius: float = 0.01
    torque_scaling: float = 1000.0


def force_closure(points: np.ndarray, normals: np.ndarray, friction: float | np.ndarray) -> np.ndarray:
    """Two-point antipodal test: each contact's inward normal within arctan µ of the line to the other.

    As Dex-Net's ``force_closure``, the absolute projection is used, so the normal's sign is ignored.

    Parameters
    ----------
    points : (..., 2, 3) float64 contact points, metres.
    normals : (..., 2, 3) float64 unit surface normals.
    friction : float or (...,) friction coefficient µ ≥ 0.

    Returns
    -------
    (...,) bool
    """
    points = np.asarray(points, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    line = points[..., 1, :] - points[..., 0, :]
    length = np.linalg.norm(line, axis=-1)
    safe = np.where(length > 0, length, 1.0)
    line = line / safe[..., None]
    cos_limit = np.cos(np.arctan(np.asarray(friction, dtype=np.float64)))
    cos0 = np.abs(np.einsum("...i,...i->...", normals[..., 0, :], line))
    cos1 = np.abs(np.einsum("...i,...i->...", normals[..., 1, :], line))
    return (length > 0) & (cos0 >= cos_limit) & (cos1 >= cos_limit)


def _tangent_angles(count: int) -> np.ndarray:
    """(count,) the angles Dex-Net's tangent search tries, radians: 0, then a step of 2π/count added each time
    (accumulated as it accumulates them, so the grid carries the same rounding)."""
    angles = np.empty(count)
    theta, step = 0.0, 2.0 * np.pi / float(count)
    for i in range(count):
        angles[i] = theta
        theta = theta + step
    return angles


# Dex-Net's Contact3D.tangents(max_samples=1000): the first tangent is the best of 1,000 directions.
TANGENT_ANGLES = _tangent_angles(1000)
_TANGENT_COS, _TANGENT_SIN = np.cos(TANGENT_ANGLES), np.sin(TANGENT_ANGLES)
# Contacts per block of the tangent search: bounds its (block, 1000) score array to a few MB.
_TANGENT_BLOCK = 1024


def cone_tangents(inward: np.ndarray, object_x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The friction cone's tangent basis (t1, t2) at each contact, as Dex-Net's ``Contact3D.tangents`` finds it.

    The tangent plane's basis (x, y) is the second and third left singular vector of the inward normal as a
    3 × 1 matrix, y flipped if needed so that x × y points along the normal. t1 is the direction
    cos θ x + sin θ y with the largest component along the object x axis, over the 1,000 angles of
    :data:`TANGENT_ANGLES` (the first of equal maxima; θ = 0 when no direction has a positive component, as
    when the normal is parallel to the x axis); t2 = n × t1. The discrete search leaves t1 up to π/1000 rad
    from the exact projection of x, which moves ε by up to about a percent: it is kept so that ε equals
    Dex-Net's on the same contacts.

    Parameters
    ----------
    inward : (m, 3) float64
        Unit inward normals.
    object_x : (3,) or (m, 3) float64
        The object frame's x axis in the frame of the normals.

    Returns
    -------
    t1, t2 : (m, 3) float64 unit tangents.
    """
    inward = np.asarray(inward, dtype=np.float64).reshape(-1, 3)
    target = np.broadcast_to(np.asarray(object_x, dtype=np.float64), inward.shape)
    basis = np.linalg.svd(inward[:, :, None])[0]  # (m, 3, 3): column 0 is ±n, columns 1-2 span its plane
    x, y = basis[:, :, 1], basis[:, :, 2]
    y = np.where((np.einsum("mi,mi->m", np.cross(x, y), inward) < 0)[:, None], -y, y)
    x_along, y_along = np.einsum("mi,mi->m", x, target), np.einsum("mi,mi->m", y, target)
    theta = np.zeros(len(inward))
    for start in range(0, len(inward), _TANGENT_BLOCK):
        block = slice(start, start + _TANGENT_BLOCK)
        score = _TANGENT_COS * x_along[block, None] + _TANGENT_SIN * y_along[block, None]
        best = np.argmax(score, axis=1)
        theta[block] = np.where(score[np.arange(len(best)), best] > 0.0, TANGENT_ANGLES[best], 0.0)
    t1 = np.cos(theta)[:, None] * x + np.sin(theta)[:, None] * y
    return t1, np.cross(inward, t1)


def grasp_matrices(
    points: np.ndarray,
    normals: np.ndarray,
    jaw_dirs: np.ndarray,
    com: np.ndarray,
    friction: np.ndarray,
    model: WrenchModel,
    object_x: np.ndarray | None = None,
    torque_scaling: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Grasp (wrench) matrices of m two-contact grasps.

    Parameters
    ----------
    points, normals, jaw_dirs : (m, 2, 3) float64
        Contact points (metres), unit OUTWARD normals, unit jaw closing directions.
    com : (m, 3) float64
        Centre of mass, metres.
    friction : (m,) float64
        Friction coefficient per grasp.
    object_x : (3,) or (m, 3) float64, optional
        The object's x axis in the frame of the points, which the cones' first tangent follows
        (:func:`cone_tangents`); default [1, 0, 0]: the points are in the object frame.
    torque_scaling : (m,) float64, optional
        Torque scaling per grasp (the robust metric perturbs it); default ``model.torque_scaling``.

    Returns
    -------
    G : (m, 6, 2·model.cone_faces + 4·model.soft_fingers) float64
        Columns are wrenches: force (N) over torque_scaling × torque (N·m).
    in_cone : (m,) bool
        Both jaw directions lie inside their friction cones; ε is 0 where False.
    """
    cone_faces, m = model.cone_faces, len(points)
    scaling = np.broadcast_to(model.torque_scaling if torque_scaling is None else torque_scaling, (m,))
    scaling = scaling[:, None, None, None]
    inward = -normals
    axis_x = np.broadcast_to(_X_AXIS if object_x is None else object_x, (m, 3))
    t1, t2 = cone_tangents(inward.reshape(-1, 3), np.repeat(axis_x, 2, axis=0))
    t1, t2 = t1.reshape(m, 2, 3), t2.reshape(m, 2, 3)
    mu = friction[:, None, None]
    angles = 2.0 * np.pi * np.arange(cone_faces) / cone_faces
    # (m, 2, k, 3) cone edge vectors: n_in + µ (t1 cos + t2 sin)
    cone = inward[:, :, None, :] + mu[..., None] * (
        np.cos(angles)[None, None, :, None] * t1[:, :, None, :]
        + np.sin(angles)[None, None, :, None] * t2[:, :, None, :]
    )
    normal_part = np.einsum("mci,mci->mc", jaw_dirs, inward)
    tangential = np.linalg.norm(jaw_dirs - normal_part[..., None] * inward, axis=-1)
    in_cone = ((normal_part > 0) & (tangential <= friction[:, None] * normal_part)).all(axis=1)
    magnitude = np.maximum(normal_part, 0.0)  # (m,2)

    forces = magnitude[..., None, None] * cone  # (m,2,k,3)
    arms = points - com[:, None, :]  # (m,2,3)
    torques = np.cross(arms[:, :, None, :], forces)  # (m,2,k,3)
    wrenches = [np.concatenate([forces, scaling * torques], axis=-1).reshape(m, 2 * cone_faces, 6)]
    if model.soft_fingers:
        torsion = (np.pi * model.finger_radius**2) * friction[:, None, None] * magnitude[..., None] * inward
        torsion = scaling[:, :, 0] * torsion  # (m,2,3)
        zeros = np.zeros_like(torsion)
        soft = np.concatenate([np.concatenate([zeros, torsion], -1), np.concatenate([zeros, -torsion], -1)], axis=1)
        wrenches.append(soft)
    return np.concatenate(wrenches, axis=1).transpose(0, 2, 1), in_cone


def epsilon_from_wrenches(G: np.ndarray) -> float:
    """Ferrari–Canny ε of one grasp matrix: distance from the origin to the nearest facet of the convex hull
    of its columns when the origin lies strictly inside, else 0.

    Qhull's facet equations (unit outward normal n, offset b, n·x + b ≤ 0 inside) give the distance from the
    origin to each facet plane directly as −b. For an interior point the nearest boundary point lies on the
    nearest facet plane, which is the same value Dex-Net obtains with one QP per facet. Degenerate
    (rank-deficient) wrench sets raise in Qhull and give 0.

    G : (6, k) float64.
    """
    if not np.all(np.isfinite(G)):
        return 0.0
    try:
        hull = ConvexHull(G.T, qhull_options=_QHULL_OPTIONS)
    except (QhullError, ValueError):
        return 0.0
    distance = float(np.min(-hull.equations[:, -1]))
    return distance if distance > _ON_BOUNDARY else 0.0


def ferrari_canny_l1(
    points: np.ndarray,
    normals: np.ndarray,
    jaw_dirs: np.ndarray,
    com: np.ndarray,
    friction: float = 0.5,
    cone_faces: int = 8,
    soft_fingers: bool = True,
    finger_radius: float = 0.01,
    torque_scaling: float = 1000.0,
    object_x: np.ndarray | None = None,
) -> float:
    """Ferrari–Canny ε (L1) of a two-contact grasp, exactly as Dex-Net computes it.

    Parameters
    ----------
    points : (2, 3) contact points, metres.
    normals : (2, 3) unit OUTWARD surface normals at the contacts.
    jaw_dirs : (2, 3) unit direction each jaw closes in.
    com : (3,) centre of mass, metres.
    friction : friction coefficient µ.
    cone_faces : friction-cone faces.
    soft_fingers : add the ±π r² µ n torsion columns.
    finger_radius : soft-finger radius r, metres.
    torque_scaling : multiplier of torques in the wrench space.
    object_x : (3,) the object's x axis, when the inputs are not in the object frame (default [1, 0, 0]);
        the cone's first tangent follows it.

    Returns
    -------
    ε ≥ 0; 0 when a jaw direction lies outside its friction cone or the hull is degenerate.
    """
    return float(
        epsilon_batch(
            np.asarray(points, dtype=np.float64)[None],
            np.asarray(normals, dtype=np.float64)[None],
            np.asarray(jaw_dirs, dtype=np.float64)[None],
            np.asarray(com, dtype=np.float64).reshape(1, 3),
            np.array([friction], dtype=np.float64),
            WrenchModel(cone_faces, soft_fingers, finger_radius, torque_scaling),
            object_x=object_x,
        )[0]
    )


def epsilon_batch(
    points: np.ndarray,
    normals: np.ndarray,
    jaw_dirs: np.ndarray,
    com: np.ndarray,
    friction: np.ndarray,
    model: WrenchModel,
    valid: np.ndarray | None = None,
    object_x: np.ndarray | None = None,
    torque_scaling: np.ndarray | None = None,
) -> np.ndarray:
    """Ferrari–Canny ε of m grasps (shapes as :func:`grasp_matrices`); 0 where ``valid`` (m,) is False."""
    G, in_cone = grasp_matrices(points, normals, jaw_dirs, com, friction, model, object_x, torque_scaling)
    ok = in_cone if valid is None else in_cone & valid
    eps = np.zeros(len(points))
    for i in np.flatnonzero(ok):
        eps[i] = epsilon_from_wrenches(G[i])
    return eps


@dataclass(frozen=True)
class Perturbations:
    """The Monte-Carlo draws of the robust metric for n grasps × s samples (dexnet2-facts.md §3.3).

    obj_rot : (n, s, 3, 3) object rotation; obj_trans : (n, s, 3) metres; com_offset : (n, s, 3) metres
    (the centre of mass in the object frame); grasp_trans : (n, s, 3) metres; grasp_rot : (n, s, 3, 3)
    rotation applied to the jaw axis; friction : (n, s); torque_scaling : (n, s); width : (n, s) the gripper's
    opening, metres.
    """

    obj_rot: np.ndarray
    obj_trans: np.ndarray
    com_offset: np.ndarray
    grasp_trans: np.ndarray
    grasp_rot: np.ndarray
    friction: np.ndarray
    torque_scaling: np.ndarray
    width: np.ndarray


def sample_perturbations(n: int, spec, width: float, rng: np.random.Generator) -> Perturbations:
    """Draw the robust metric's perturbations for n grasps from ``spec`` (a :class:`QualitySpec`).

    Rotations are exp([ξ]×) with ξ ~ N(0, σ² I); translations N(0, σ² I); friction
    N(µ, variance) clipped at 0 (release) or to [0, 1] (supplement), per ``spec.friction_clip``; torque scaling
    N(scaling, variance); the opening N(``width`` metres, σ²), clipped at 0. Draws added since the first
    release come last, so the earlier ones keep their values for a given generator. With
    ``spec.obj_prealloc_samples`` k > 0 the object is drawn k times for all n grasps, and sample j of each grasp
    uses draw j mod k, as Dex-Net's preallocated object samples (read-only views, and fewer draws, so every later
    draw comes from another point of the generator). With
    ``spec.object_perturbation`` 'dexnet' the object draw acts as in Dex-Net's code (:func:`dexnet_object_draw`):
    the same draws, another pose of the surface and another centre of mass.
    """
    s = spec.num_quality_samples

    def rotations(sigma: float, count: int) -> np.ndarray:
        return Rotation.from_rotvec(rng.normal(0.0, sigma, size=(count, 3))).as_matrix()

    k = spec.obj_prealloc_samples
    if k == 0:
        obj_rot = rotations(spec.sigma_obj_rot_rad, n * s).reshape(n, s, 3, 3)
        obj_trans = rng.normal(0.0, spec.sigma_obj_trans_m, size=(n, s, 3))
        com_offset = rng.normal(0.0, spec.sigma_obj_com_m, size=(n, s, 3))
    else:  # k draws shared by every grasp, sample j using draw j mod k
        cycle = np.arange(s) % k
        obj_rot = np.broadcast_to(rotations(spec.sigma_obj_rot_rad, k)[cycle], (n, s, 3, 3))
        obj_trans = np.broadcast_to(rng.normal(0.0, spec.sigma_obj_trans_m, size=(k, 3))[cycle], (n, s, 3))
        com_offset = np.broadcast_to(rng.normal(0.0, spec.sigma_obj_com_m, size=(k, 3))[cycle], (n, s, 3))
    grasp_rot = rotations(spec.sigma_grasp_rot_rad, n * s).reshape(n, s, 3, 3)
    grasp_trans = rng.normal(0.0, spec.sigma_grasp_trans_m, size=(n, s, 3))
    friction = spec.friction_coef + np.sqrt(spec.friction_variance) * rng.standard_normal(size=(n, s))
    friction = np.clip(friction, 0.0, 1.0 if spec.friction_clip == "unit" else None)
    scaling = spec.torque_scaling + np.sqrt(spec.torque_scaling_variance) * rng.standard_normal(size=(n, s))
    opening = np.maximum(width + spec.sigma_gripper_width_m * rng.standard_normal(size=(n, s)), 0.0)
    if spec.object_perturbation == "dexnet":
        obj_trans, com_offset = dexnet_object_draw(obj_rot, obj_trans, com_offset)
    return Perturbations(obj_rot, obj_trans, com_offset, grasp_trans, grasp_rot, friction, scaling, opening)


def dexnet_object_draw(R: np.ndarray, t: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Dex-Net's object draw (R, t, z) as the rigid pose of the surface the jaws meet, and the centre of mass in
    the object frame: its mesh and centre of mass move by δ(x) = Rᵀx + t, its distance grid by δ⁻¹(x) = R(x − t).

    R : (n, s, 3, 3); t, z : (n, s, 3) metres. Returns the surface's translation −R t (its rotation is R) and
    the centre of mass R⁻¹(δ(z) + R t) = RᵀRᵀz + Rᵀt + t, both (n, s, 3) metres.
    """
    Rt = R.transpose(0, 1, 3, 2)
    surface_trans = -np.einsum("nsij,nsj->nsi", R, t)
    com = np.einsum("nsij,nsj->nsi", Rt, np.einsum("nsij,nsj->nsi", Rt, z) + t) + t
    return surface_trans, com


def robust_ferrari_canny(
    mesh: trimesh.Trimesh,
    centers: np.ndarray,
    axes: np.ndarray,
    width: float,
    spec,
    finger_radius: float,
    rng: np.random.Generator,
    close: JawCloser | None = None,
) -> np.ndarray:
    """Robust ε: the mean of Ferrari–Canny ε over ``spec.num_quality_samples`` perturbed configurations.

    Each sample perturbs the object pose and centre of mass, the gripper pose and opening, the friction
    coefficient and the torque scaling (:func:`sample_perturbations`), and finds the contacts again by
    closing the jaws on the perturbed object. The perturbed gripper is expressed in the perturbed object's
    frame, so every sample's rays are cast against the one unperturbed mesh in a single batch; the cones'
    first tangent follows the unperturbed x axis (Dex-Net's world x), expressed in that frame too. Dex-Net
    also perturbs the approach angle, which nothing in this metric reads (it does not check the approach).

    Parameters
    ----------
    mesh : watertight object mesh, metres, centre of mass at the origin.
    centers : (n, 3) grasp centres, metres; axes : (n, 3) unit jaw axes; width : opening, metres.
    spec : :class:`factory.core.spec.QualitySpec`.
    close : the contact model (:func:`workers.grasps.closing.jaw_closer`); None casts rays against ``mesh``.

    Returns
    -------
    (n,) float64 robust ε.
    """
    centers = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
    axes = np.asarray(axes, dtype=np.float64).reshape(-1, 3)
    n, s = len(centers), spec.num_quality_samples
    if n == 0:
        return np.zeros(0)
    p = sample_perturbations(n, spec, width, rng)
    world_centers = centers[:, None, :] + p.grasp_trans  # (n,s,3)
    world_axes = np.einsum("nsij,nj->nsi", p.grasp_rot, axes)
    # Into the perturbed object's frame: x_obj = Rᵀ (x − t).
    inv = p.obj_rot.transpose(0, 1, 3, 2)
    obj_centers = np.einsum("nsij,nsj->nsi", inv, world_centers - p.obj_trans)
    obj_axes = np.einsum("nsij,nsj->nsi", inv, world_axes)
    if close is None:
        close = partial(close_jaws, mesh)
    contacts = close(obj_centers.reshape(-1, 3), obj_axes.reshape(-1, 3), p.width.reshape(-1))
    eps = epsilon_batch(
        contacts.points,
        contacts.normals,
        contacts.jaw_dirs,
        p.com_offset.reshape(-1, 3),
        p.friction.reshape(-1),
        WrenchModel(spec.num_cone_faces, spec.soft_fingers, finger_radius, spec.torque_scaling),
        valid=contacts.valid,
        object_x=p.obj_rot[:, :, 0, :].reshape(-1, 3),  # Rᵀ e_x: row 0 of R
        torque_scaling=p.torque_scaling.reshape(-1),
    )
    return eps.reshape(n, s).mean(axis=1)
