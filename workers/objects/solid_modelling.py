"""Solid-modelling helpers for the procedural shapes (:mod:`workers.objects.shapes`).

Solids are manifold3d manifolds (revolve, extrude, hull, booleans, warps) built from shapely 2-D outlines, or
trimesh meshes for the star-shaped ones; lengths are metres. Every function is a pure function of its numbers, so
the same recipe gives byte-identical geometry anywhere.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TypeAlias

import manifold3d
import numpy as np
import trimesh
from manifold3d import CrossSection, Manifold
from shapely.geometry import Polygon, box

# Facets around a full turn: smooth enough for grasp contacts, small enough to keep meshes at ~1-3k faces.
SEGMENTS = 40
# Facets of the spheres that round limbs, handles and corners.
BALL_SEGMENTS = 16
# Triangles a bent sheet and a scanned surface are refined to, about: enough to carry the warp.
BENT_TRIANGLES = 500
SCAN_TRIANGLES = 900

Solid: TypeAlias = Manifold | trimesh.Trimesh


def as_trimesh(solid: Solid) -> trimesh.Trimesh:
    """The solid as a trimesh mesh, float64 vertices in metres, as built (no processing)."""
    if isinstance(solid, trimesh.Trimesh):
        return solid
    mesh = solid.to_mesh64()
    return trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts), process=False)


def revolve(profile: list[tuple[float, float]], segments: int = SEGMENTS) -> Manifold:
    """Revolve a closed counter-clockwise (radius, height) profile about the z axis; points on the axis close it."""
    return CrossSection([np.asarray(profile, dtype=np.float64)]).revolve(segments)


def cross_section(polygon: Polygon) -> CrossSection:
    """A shapely polygon (holes allowed) as a manifold3d cross-section."""
    rings = [np.asarray(polygon.exterior.coords)[:-1]] + [np.asarray(r.coords)[:-1] for r in polygon.interiors]
    return CrossSection(rings, manifold3d.FillRule.EvenOdd)


def extrude(polygon: Polygon, height: float) -> Manifold:
    """Extrude a shapely polygon (holes allowed) from z = 0 to z = height."""
    return cross_section(polygon).extrude(height)


def slab(polygon: Polygon, thickness: float) -> Manifold:
    """Extrude a shapely polygon symmetrically about z = 0."""
    return extrude(polygon, thickness).translate((0.0, 0.0, -thickness / 2))


def rod(radius: float, length: float, axis: str, center: tuple[float, float, float], segments: int = 24) -> Manifold:
    """A cylinder of ``length`` along ``axis`` ('x', 'y' or 'z') centred at ``center``."""
    cylinder = Manifold.cylinder(length, radius, radius, segments, True)
    turn = {"x": (0.0, 90.0, 0.0), "y": (90.0, 0.0, 0.0), "z": (0.0, 0.0, 0.0)}[axis]
    return cylinder.rotate(turn).translate(center)


def cuboid(size: tuple[float, float, float], center: tuple[float, float, float]) -> Manifold:
    """A box of ``size`` centred at ``center``."""
    return Manifold.cube(size, True).translate(center)


def ball(radius: float, center: tuple[float, float, float]) -> Manifold:
    """A sphere of ``BALL_SEGMENTS`` facets around."""
    return Manifold.sphere(radius, BALL_SEGMENTS).translate(center)


def limb(a: tuple[float, float, float], b: tuple[float, float, float], ra: float, rb: float) -> Manifold:
    """A round-ended rod from point ``a`` (radius ``ra``) to point ``b`` (radius ``rb``), tapering between."""
    return Manifold.batch_hull([ball(ra, a), ball(rb, b)])


def union(parts: list[Manifold]) -> Manifold:
    """The boolean union of ``parts``."""
    return Manifold.batch_boolean(parts, manifold3d.OpType.Add)


def rounded(polygon: Polygon, radius: float) -> Polygon:
    """Fillet the concave corners by ``radius`` and round the convex ones by half of it."""
    closed = polygon.buffer(radius, quad_segs=4).buffer(-radius, quad_segs=4)
    return closed.buffer(-radius / 2, quad_segs=4).buffer(radius / 2, quad_segs=4)


def rounded_rect(length: float, width: float, radius: float) -> Polygon:
    """A rectangle centred on the origin, ``length`` along x, with corners rounded by ``radius``."""
    return box(-length / 2 + radius, -width / 2 + radius, length / 2 - radius, width / 2 - radius).buffer(
        radius, quad_segs=4
    )


def rounded_box(size: tuple[float, float, float], radius: float) -> Manifold:
    """A box of ``size`` centred on the origin with every edge rounded by ``radius``: the hull of 8 balls."""
    half = np.asarray(size) / 2 - radius
    corners = [
        ball(radius, (sx * half[0], sy * half[1], sz * half[2])) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)
    ]
    return Manifold.batch_hull(corners)


def shell_profile(
    inner_radius: float, radius: float, base: float, height: float, wall: float, n: int = 10
) -> list[tuple[float, float]]:
    """A rounded open vessel's profile: the outside from (inner_radius, base) up to the rim (radius,
    base + height), then the inside back down to the axis at base + wall. Meant to follow a foot or stem."""
    theta = np.linspace(0.0, math.pi / 2, n)
    outer = [(inner_radius + (radius - inner_radius) * math.sin(a), base + height * (1 - math.cos(a))) for a in theta]
    inner = [((radius - wall) * math.sin(a), base + wall + (height - wall) * (1 - math.cos(a))) for a in theta[::-1]]
    return outer + inner


def refined(solid: Manifold, triangles: int) -> Manifold:
    """The solid with its edges split to give about ``triangles`` triangles over its surface, so a warp shows."""
    # An equilateral triangle of side s has area 0.433 s².
    step = math.sqrt(solid.surface_area() / (0.433 * triangles))
    return solid.refine_to_length(step)


def lifted(solid: Manifold, lift: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> Manifold:
    """Shift every point of the solid by ``lift(x, y)`` in z: a vertical shear, which never self-intersects."""

    def warp(v: np.ndarray) -> np.ndarray:
        out = np.array(v, dtype=np.float64)
        out[:, 2] += lift(out[:, 0], out[:, 1])
        return out

    return refined(solid, BENT_TRIANGLES).warp_batch(warp)


def radial_mesh(radius_of: Callable[[np.ndarray], np.ndarray], subdivisions: int = 3) -> trimesh.Trimesh:
    """A star-shaped solid: icosphere directions (n, 3) mapped to points at ``radius_of(directions)`` (n,) m."""
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    directions = np.asarray(sphere.vertices, dtype=np.float64)
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    vertices = directions * radius_of(directions)[:, None]
    return trimesh.Trimesh(vertices, np.asarray(sphere.faces), process=False)


def superquadric_radius(semi_axes: list[float], exponents: list[float]) -> Callable[[np.ndarray], np.ndarray]:
    """The radius along unit directions (n, 3) of the superquadric with ``semi_axes`` (m) and exponents (e1, e2)."""
    a = np.asarray(semi_axes)
    e1, e2 = exponents

    def radius(d: np.ndarray) -> np.ndarray:
        # The inside-outside function is homogeneous of degree 2/e1 in the radius.
        q = np.abs(d / a)
        f = (q[:, 0] ** (2 / e2) + q[:, 1] ** (2 / e2)) ** (e2 / e1) + q[:, 2] ** (2 / e1)
        return f ** (-e1 / 2)

    return radius
