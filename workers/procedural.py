"""Procedural objects: seeded, parametric household and industrial shapes built as watertight solids.

Each object is an :class:`ObjectRecipe`: a family, a variant within it and a few plain numbers. The
recipe is drawn once from a caller-supplied generator (:func:`sample_recipe`) and recorded in the
catalog; the mesh is a pure function of it (:func:`build_mesh`), so a recipe rebuilds byte-identical
geometry anywhere. Sizes are a few centimetres; aspect ratios stay below about 3:1 because mesh
preparation scales the smallest extent to the target (4 cm), which would blow a thin shape up.
Solid modelling uses manifold3d (revolve, extrude, hull, booleans) and shapely for 2-D profiles.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import manifold3d
import numpy as np
import shapely
import shapely.affinity
import trimesh
from manifold3d import CrossSection, Manifold
from shapely.geometry import Polygon, box

# Facets around a full turn: smooth enough for grasp contacts, small enough to keep meshes at ~1-3k faces.
SEGMENTS = 40
# Parameters are rounded to 0.1 mm (or 1e-4 of a unit) so catalog entries stay readable.
DIGITS = 4


@dataclass(frozen=True)
class ObjectRecipe:
    """Everything needed to rebuild one procedural object.

    ``params`` holds only JSON-serialisable plain values (str, int, float, lists of them); lengths are
    metres. ``params["variant"]`` names the shape within the family.
    """

    object_id: str
    family: str
    index: int
    params: dict[str, Any]


class Variant(NamedTuple):
    """How to draw a variant's parameters and how to build its solid from them."""

    sample: Callable[[np.random.Generator], dict[str, Any]]
    build: Callable[[dict[str, Any]], Manifold | trimesh.Trimesh]


def object_id_for(index: int) -> str:
    """The catalog id of procedural object ``index``: 'p' and five or more digits."""
    return f"p{index:05d}"


def sample_recipe(index: int, family: str, rng: np.random.Generator) -> ObjectRecipe:
    """Draw the variant and parameters of object ``index`` of ``family`` from ``rng``."""
    if family not in FAMILIES:
        raise ValueError(f"unknown object family '{family}' (known: {', '.join(FAMILIES)})")
    variants = FAMILIES[family]
    name = list(variants)[int(rng.integers(len(variants)))]
    params = {"variant": name, **variants[name].sample(rng)}
    return ObjectRecipe(object_id=object_id_for(index), family=family, index=index, params=params)


def build_mesh(recipe: ObjectRecipe) -> trimesh.Trimesh:
    """The recipe's solid as a watertight triangle mesh, float64 vertices in metres."""
    try:
        variant = FAMILIES[recipe.family][recipe.params["variant"]]
    except KeyError:
        raise ValueError(
            f"{recipe.object_id}: unknown family/variant {recipe.family}/{recipe.params.get('variant')}"
        ) from None
    solid = variant.build(recipe.params)
    if isinstance(solid, trimesh.Trimesh):
        return solid
    mesh = solid.to_mesh64()
    return trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts), process=False)


# -- drawing helpers -----------------------------------------------------------------------------


def _u(rng: np.random.Generator, low: float, high: float) -> float:
    return round(float(rng.uniform(low, high)), DIGITS)


def _choice(rng: np.random.Generator, options: tuple[int, ...]) -> int:
    return int(options[int(rng.integers(len(options)))])


# -- solid-modelling helpers ---------------------------------------------------------------------


def _revolve(profile: list[tuple[float, float]], segments: int = SEGMENTS) -> Manifold:
    """Revolve a closed (radius, height) profile about the z axis; points on the axis close the solid."""
    return CrossSection([np.asarray(profile, dtype=np.float64)]).revolve(segments)


def _section(polygon: Polygon) -> CrossSection:
    rings = [np.asarray(polygon.exterior.coords)[:-1]] + [np.asarray(r.coords)[:-1] for r in polygon.interiors]
    return CrossSection(rings, manifold3d.FillRule.EvenOdd)


def _extrude(polygon: Polygon, height: float) -> Manifold:
    """Extrude a shapely polygon (holes allowed) from z = 0 to z = height."""
    return _section(polygon).extrude(height)


def _rod(radius: float, length: float, axis: str, center: tuple[float, float, float], segments: int = 24) -> Manifold:
    """A cylinder of ``length`` along ``axis`` ('x', 'y' or 'z') centred at ``center``."""
    rod = Manifold.cylinder(length, radius, radius, segments, True)
    turn = {"x": (0.0, 90.0, 0.0), "y": (90.0, 0.0, 0.0), "z": (0.0, 0.0, 0.0)}[axis]
    return rod.rotate(turn).translate(center)


def _union(parts: list[Manifold]) -> Manifold:
    return Manifold.batch_boolean(parts, manifold3d.OpType.Add)


def _rounded(polygon: Polygon, radius: float) -> Polygon:
    """Fillet the concave corners by ``radius`` and round the convex ones by half of it."""
    closed = polygon.buffer(radius, quad_segs=4).buffer(-radius, quad_segs=4)
    return closed.buffer(-radius / 2, quad_segs=4).buffer(radius / 2, quad_segs=4)


def _radial_mesh(radius_of: Callable[[np.ndarray], np.ndarray], subdivisions: int = 3) -> trimesh.Trimesh:
    """A star-shaped solid: icosphere directions (n, 3) mapped to points at ``radius_of(directions)`` (n,) m."""
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    directions = np.asarray(sphere.vertices, dtype=np.float64)
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    vertices = directions * radius_of(directions)[:, None]
    return trimesh.Trimesh(vertices, np.asarray(sphere.faces), process=False)


# -- box: boxes and prisms -----------------------------------------------------------------------


def _sample_rounded_box(rng: np.random.Generator) -> dict[str, Any]:
    size = [_u(rng, 0.03, 0.08) for _ in range(3)]
    size[2] = round(max(size[2], max(size) / 2.5), DIGITS)
    return {"size": size, "corner_radius": _u(rng, 0.001, 0.2 * min(size))}


def _build_rounded_box(p: dict[str, Any]) -> Manifold:
    half = np.asarray(p["size"]) / 2 - p["corner_radius"]
    corners = [
        Manifold.sphere(p["corner_radius"], 16).translate((sx * half[0], sy * half[1], sz * half[2]))
        for sx in (-1, 1)
        for sy in (-1, 1)
        for sz in (-1, 1)
    ]
    return Manifold.batch_hull(corners)


def _sample_prism(rng: np.random.Generator) -> dict[str, Any]:
    radius = _u(rng, 0.02, 0.035)
    return {"sides": _choice(rng, (3, 5, 6, 8)), "radius": radius, "height": _u(rng, 0.8 * radius, 3.5 * radius)}


def _build_prism(p: dict[str, Any]) -> Manifold:
    return CrossSection.circle(p["radius"], p["sides"]).extrude(p["height"])


def _sample_stepped_block(rng: np.random.Generator) -> dict[str, Any]:
    width = _u(rng, 0.05, 0.08)
    return {
        "steps": _choice(rng, (2, 3)),
        "width": width,
        "height": _u(rng, 0.4 * width, 0.8 * width),
        "depth": _u(rng, 0.45 * width, 0.8 * width),
    }


def _build_stepped_block(p: dict[str, Any]) -> Manifold:
    n, w, h = p["steps"], p["width"], p["height"]
    outline = [(0.0, 0.0), (w, 0.0)]
    for k in range(n):
        outline += [(w * (1 - k / n), h * (k + 1) / n), (w * (1 - (k + 1) / n), h * (k + 1) / n)]
    outline[-1] = (0.0, h)
    return _extrude(Polygon(outline), p["depth"])


# -- cylinder: cans, bottles, vases (revolved profiles) ------------------------------------------


def _sample_can(rng: np.random.Generator) -> dict[str, Any]:
    radius = _u(rng, 0.02, 0.04)
    return {"radius": radius, "height": _u(rng, 1.2 * radius, 4.5 * radius), "rim": _u(rng, 0.001, 0.004)}


def _build_can(p: dict[str, Any]) -> Manifold:
    r, h, c = p["radius"], p["height"], p["rim"]
    # A recessed lid and base with a lip, like a food can.
    profile = [
        (0.0, c),
        (r - 2 * c, c),
        (r - c, 0.0),
        (r, c / 2),
        (r, h - c / 2),
        (r - c, h),
        (r - 2 * c, h - c),
        (0.0, h - c),
    ]
    return _revolve(profile)


def _sample_bottle(rng: np.random.Generator) -> dict[str, Any]:
    radius = _u(rng, 0.018, 0.03)
    return {
        "radius": radius,
        "body_height": _u(rng, 2.0 * radius, 3.5 * radius),
        "shoulder_height": _u(rng, 0.6 * radius, 1.4 * radius),
        "neck_radius": _u(rng, 0.3 * radius, 0.5 * radius),
        "neck_height": _u(rng, 0.4 * radius, 1.0 * radius),
    }


def _build_bottle(p: dict[str, Any]) -> Manifold:
    r, hb, hs, rn, hn = p["radius"], p["body_height"], p["shoulder_height"], p["neck_radius"], p["neck_height"]
    profile = [(0.0, 0.0), (r * 0.9, 0.0), (r, 0.1 * r)]
    for t in np.linspace(0.0, 1.0, 9):
        profile.append((float(rn + (r - rn) * math.cos(t * math.pi / 2) ** 1.5), hb + hs * float(t)))
    cap = 1.25 * rn
    top = hb + hs + hn
    profile += [(rn, top - 0.6 * hn), (cap, top - 0.6 * hn), (cap, top), (0.0, top)]
    return _revolve(profile)


def _sample_vase(rng: np.random.Generator) -> dict[str, Any]:
    radius = _u(rng, 0.02, 0.035)
    return {
        "radius": radius,
        "height": _u(rng, 2.0 * radius, 3.5 * radius),
        "bulge": _u(rng, 0.15, 0.35),
        "waves": _u(rng, 0.8, 1.6),
        "phase": _u(rng, 0.0, math.pi),
    }


def _build_vase(p: dict[str, Any]) -> Manifold:
    r, h = p["radius"], p["height"]
    z = np.linspace(0.0, h, 14)
    radius = r * (1.0 + p["bulge"] * np.sin(2 * math.pi * p["waves"] * z / h + p["phase"]))
    return _revolve([(0.0, 0.0), *zip(radius.tolist(), z.tolist(), strict=True), (0.0, h)])


# -- ellipsoid: ellipsoids, eggs, superquadrics --------------------------------------------------


def _semi_axes(rng: np.random.Generator) -> list[float]:
    # Longest 2.5-4 cm, the others 40-90 % of it: visibly not a sphere, at most 2.5:1.
    longest = _u(rng, 0.025, 0.04)
    return [longest, _u(rng, 0.55 * longest, 0.9 * longest), _u(rng, 0.4 * longest, 0.8 * longest)]


def _sample_ellipsoid(rng: np.random.Generator) -> dict[str, Any]:
    return {"semi_axes": _semi_axes(rng)}


def _build_ellipsoid(p: dict[str, Any]) -> trimesh.Trimesh:
    a = np.asarray(p["semi_axes"])
    return _radial_mesh(lambda d: 1.0 / np.linalg.norm(d / a, axis=1))


def _sample_superquadric(rng: np.random.Generator) -> dict[str, Any]:
    return {"semi_axes": _semi_axes(rng), "exponents": [_u(rng, 0.35, 1.0), _u(rng, 0.35, 1.0)]}


def _build_superquadric(p: dict[str, Any]) -> trimesh.Trimesh:
    a = np.asarray(p["semi_axes"])
    e1, e2 = p["exponents"]

    def radius(d: np.ndarray) -> np.ndarray:
        # The inside-outside function is homogeneous of degree 2/e1 in the radius.
        q = np.abs(d / a)
        f = (q[:, 0] ** (2 / e2) + q[:, 1] ** (2 / e2)) ** (e2 / e1) + q[:, 2] ** (2 / e1)
        return f ** (-e1 / 2)

    return _radial_mesh(radius, subdivisions=4)


def _sample_egg(rng: np.random.Generator) -> dict[str, Any]:
    radius = _u(rng, 0.018, 0.03)
    return {"radius": radius, "top": _u(rng, 1.4 * radius, 1.9 * radius), "bottom": _u(rng, 0.9 * radius, 1.1 * radius)}


def _build_egg(p: dict[str, Any]) -> Manifold:
    theta = np.linspace(0.0, math.pi, 17)
    half = np.where(theta < math.pi / 2, p["bottom"], p["top"])
    profile = list(zip((p["radius"] * np.sin(theta)).tolist(), (-half * np.cos(theta)).tolist(), strict=True))
    return _revolve(profile)


# -- torus: tori, rings, nuts --------------------------------------------------------------------


def _sample_torus(rng: np.random.Generator) -> dict[str, Any]:
    major = _u(rng, 0.022, 0.035)
    return {"major_radius": major, "minor_radius": _u(rng, 0.45 * major, 0.75 * major)}


def _build_torus(p: dict[str, Any]) -> Manifold:
    return CrossSection.circle(p["minor_radius"], 20).translate((p["major_radius"], 0.0)).revolve(SEGMENTS)


def _sample_ring(rng: np.random.Generator) -> dict[str, Any]:
    outer = _u(rng, 0.025, 0.04)
    inner = _u(rng, 0.35 * outer, 0.7 * outer)
    return {"outer_radius": outer, "inner_radius": inner, "height": _u(rng, 0.7 * outer, 1.2 * outer)}


def _build_ring(p: dict[str, Any]) -> Manifold:
    ro, ri, h = p["outer_radius"], p["inner_radius"], p["height"]
    section = _rounded(box(ri, -h / 2, ro, h / 2), 0.25 * (ro - ri))
    return _section(section).revolve(SEGMENTS)


def _sample_nut(rng: np.random.Generator) -> dict[str, Any]:
    radius = _u(rng, 0.015, 0.025)
    return {
        "corner_radius": radius,
        "bore_radius": _u(rng, 0.4 * radius, 0.55 * radius),
        "height": _u(rng, 0.9 * radius, 1.4 * radius),
    }


def _build_nut(p: dict[str, Any]) -> Manifold:
    r, h = p["corner_radius"], p["height"]
    hexagon = CrossSection.circle(r, 6).extrude(h)
    # The 30° chamfer of a real nut: intersect with a double cone.
    chamfer = _revolve(
        [(0.0, 0.0), (0.88 * r, 0.0), (1.05 * r, 0.15 * h), (1.05 * r, 0.85 * h), (0.88 * r, h), (0.0, h)]
    )
    return (hexagon ^ chamfer) - _rod(p["bore_radius"], 2 * h, "z", (0.0, 0.0, h / 2), segments=SEGMENTS)


# -- cone: cones, frusta, pyramids ---------------------------------------------------------------


def _sample_cone(rng: np.random.Generator) -> dict[str, Any]:
    radius = _u(rng, 0.02, 0.035)
    return {"radius": radius, "height": _u(rng, 1.2 * radius, 3.5 * radius), "tip_radius": _u(rng, 0.0, 0.25 * radius)}


def _build_cone(p: dict[str, Any]) -> Manifold:
    return _revolve([(0.0, 0.0), (p["radius"], 0.0), (p["tip_radius"], p["height"]), (0.0, p["height"])])


def _sample_frustum(rng: np.random.Generator) -> dict[str, Any]:
    radius = _u(rng, 0.02, 0.035)
    return {
        "bottom_radius": radius,
        "top_radius": _u(rng, 0.3 * radius, 0.7 * radius),
        "height": _u(rng, 0.8 * radius, 2.2 * radius),
    }


def _build_frustum(p: dict[str, Any]) -> Manifold:
    r0, r1, h = p["bottom_radius"], p["top_radius"], p["height"]
    return _revolve([(0.0, 0.0), (r0, 0.0), (r0, 0.1 * h), (r1, h), (0.0, h)])


def _sample_pyramid(rng: np.random.Generator) -> dict[str, Any]:
    radius = _u(rng, 0.022, 0.035)
    return {
        "sides": _choice(rng, (3, 4, 6)),
        "radius": radius,
        "height": _u(rng, 1.0 * radius, 2.5 * radius),
        "top_scale": _u(rng, 0.0, 0.4),
    }


def _build_pyramid(p: dict[str, Any]) -> Manifold:
    base = CrossSection.circle(p["radius"], p["sides"])
    return base.extrude(p["height"], 0, 0.0, (p["top_scale"], p["top_scale"]))


# -- mug: mugs, cups, bowls (hollow solids) ------------------------------------------------------


def _sample_mug(rng: np.random.Generator) -> dict[str, Any]:
    radius = _u(rng, 0.03, 0.045)
    height = _u(rng, 1.7 * radius, 2.6 * radius)
    wall = _u(rng, 0.003, 0.006)
    return {
        "radius": radius,
        "height": height,
        "wall": wall,
        "handle_radius": _u(rng, 0.25 * height, 0.33 * height),
        "handle_thickness": _u(rng, 1.2 * wall, 2.0 * wall),
    }


def _build_mug(p: dict[str, Any]) -> Manifold:
    r, h, t = p["radius"], p["height"], p["wall"]
    body = _revolve([(0.0, 0.0), (r - t, 0.0), (r, t), (r, h), (0.0, h)])
    handle = (
        CrossSection.circle(p["handle_thickness"], 16)
        .translate((p["handle_radius"], 0.0))
        .revolve(32)
        .scale((0.8, 1.0, 1.0))
        .rotate((90.0, 0.0, 0.0))
        .translate((r, 0.0, h / 2))
    )
    cavity = _revolve([(0.0, 1.5 * t), (r - t, 1.5 * t), (r - t, 2 * h), (0.0, 2 * h)])
    return (body + handle) - cavity


def _sample_cup(rng: np.random.Generator) -> dict[str, Any]:
    top = _u(rng, 0.03, 0.042)
    return {
        "top_radius": top,
        "bottom_radius": _u(rng, 0.65 * top, 0.85 * top),
        "height": _u(rng, 1.6 * top, 2.6 * top),
        "wall": _u(rng, 0.002, 0.004),
    }


def _build_cup(p: dict[str, Any]) -> Manifold:
    r0, r1, h, t = p["bottom_radius"], p["top_radius"], p["height"], p["wall"]
    lip = 0.6 * t
    profile = [(0.0, 0.0), (r0, 0.0), (r1, h - lip), (r1 + lip, h), (r1 - t, h), (r0 - t, 2 * t), (0.0, 2 * t)]
    return _revolve(profile)


def _sample_bowl(rng: np.random.Generator) -> dict[str, Any]:
    radius = _u(rng, 0.04, 0.055)
    return {
        "radius": radius,
        "height": _u(rng, 0.7 * radius, 0.95 * radius),
        "foot_radius": _u(rng, 0.35 * radius, 0.5 * radius),
        "wall": _u(rng, 0.003, 0.005),
    }


def _build_bowl(p: dict[str, Any]) -> Manifold:
    r, h, rf, t = p["radius"], p["height"], p["foot_radius"], p["wall"]
    foot = 0.1 * h
    theta = np.linspace(0.0, math.pi / 2, 10)
    outer = [(rf + (r - rf) * math.sin(a), foot + (h - foot) * (1 - math.cos(a))) for a in theta]
    inner = [((r - t) * math.sin(a), foot + t + (h - foot - t) * (1 - math.cos(a))) for a in theta[::-1]]
    return _revolve([(0.0, 0.0), (rf, 0.0), *outer, *inner])


# -- bracket: L, T and U profiles, extruded and drilled ------------------------------------------


def _sample_bracket(rng: np.random.Generator) -> dict[str, Any]:
    length = _u(rng, 0.04, 0.07)
    return {
        "length": length,
        "height": _u(rng, 0.6 * length, 1.0 * length),
        "thickness": _u(rng, 0.005, 0.01),
        "width": _u(rng, 0.45 * length, 0.7 * length),
        "holes": int(rng.integers(2)),
        "hole_radius": _u(rng, 0.08 * length, 0.12 * length),
    }


def _flanges(kind: str, a: float, b: float, t: float) -> list[tuple[Polygon, str, float]]:
    """The flange rectangles of a bracket profile in the xy plane: (rectangle, hole axis, hole position)."""
    if kind == "L":
        return [(box(0, 0, a, t), "y", (a + t) / 2), (box(0, 0, t, b), "x", (b + t) / 2)]
    if kind == "T":
        return [(box(-a / 2, b - t, a / 2, b), "y", a / 3), (box(-t / 2, 0, t / 2, b), "x", b / 2.5)]
    return [(box(0, 0, a, t), "y", a / 2), (box(0, 0, t, b), "x", (b + t) / 2), (box(a - t, 0, a, b), "x", (b + t) / 2)]


def _build_bracket(p: dict[str, Any]) -> Manifold:
    a, b, t, w = p["length"], p["height"], p["thickness"], p["width"]
    flanges = _flanges(p["variant"], a, b, t)
    profile = _rounded(shapely.union_all([f for f, _, _ in flanges]), 0.6 * t)
    solid = _extrude(profile, w)
    if not p["holes"]:
        return solid
    drills = []
    for rect, axis, along in flanges:
        x0, y0, x1, y1 = rect.bounds
        if axis == "y":  # a flange lying along x, drilled through its thickness in y
            drills.append(_rod(p["hole_radius"], 4 * t, "y", (along, (y0 + y1) / 2, w / 2)))
        else:
            drills.append(_rod(p["hole_radius"], 4 * t, "x", ((x0 + x1) / 2, along, w / 2)))
    return solid - _union(drills)


# -- assembly: clamps, gears, mallets, pipe fittings (multi-part CSG) ----------------------------


def _sample_clamp(rng: np.random.Generator) -> dict[str, Any]:
    width = _u(rng, 0.045, 0.065)
    return {
        "width": width,
        "height": _u(rng, 1.0 * width, 1.3 * width),
        "frame": _u(rng, 0.18 * width, 0.25 * width),
        "depth": _u(rng, 0.35 * width, 0.5 * width),
        "screw_radius": _u(rng, 0.045 * width, 0.07 * width),
    }


def _build_clamp(p: dict[str, Any]) -> Manifold:
    w, h, f, d, rs = p["width"], p["height"], p["frame"], p["depth"], p["screw_radius"]
    # A C-frame open to +x; the screw comes down through the upper jaw onto a pad, turned by a T-bar.
    frame = _extrude(_rounded(box(0, 0, w, h).difference(box(f, f, 2 * w, h - f)), 0.35 * f), d)
    x = w - 0.6 * f
    bottom, top = f + 0.35 * (h - 2 * f), 1.2 * h
    screw = _rod(rs, top - bottom, "y", (x, (top + bottom) / 2, d / 2), segments=20)
    pad = _rod(2.2 * rs, 0.4 * f, "y", (x, bottom, d / 2), segments=24)
    bar = _rod(0.8 * rs, 0.7 * w, "z", (x, top, d / 2), segments=16)
    return _union([frame, screw, pad, bar])


def _sample_gear(rng: np.random.Generator) -> dict[str, Any]:
    radius = _u(rng, 0.022, 0.032)
    return {
        "teeth": int(rng.integers(10, 19)),
        "radius": radius,
        "tooth_depth": _u(rng, 0.1 * radius, 0.18 * radius),
        "thickness": _u(rng, 0.4 * radius, 0.6 * radius),
        "hub_radius": _u(rng, 0.35 * radius, 0.5 * radius),
        "hub_height": _u(rng, 0.3 * radius, 0.6 * radius),
        "bore_radius": _u(rng, 0.12 * radius, 0.2 * radius),
    }


def _build_gear(p: dict[str, Any]) -> Manifold:
    n, r, depth, th = p["teeth"], p["radius"], p["tooth_depth"], p["thickness"]
    root = r - depth
    pitch = 2 * math.pi * root / n
    tooth = Polygon([(root - depth, -0.3 * pitch), (r, -0.15 * pitch), (r, 0.15 * pitch), (root - depth, 0.3 * pitch)])
    teeth = [shapely.affinity.rotate(tooth, 360.0 * k / n, origin=(0, 0)) for k in range(n)]
    outline = shapely.union_all([shapely.Point(0, 0).buffer(root, 32), *teeth]).buffer(0.03 * r).buffer(-0.03 * r)
    wheel = _extrude(outline.simplify(1e-5), th)
    hub = _rod(p["hub_radius"], th + p["hub_height"], "z", (0.0, 0.0, (th + p["hub_height"]) / 2), segments=SEGMENTS)
    bore = _rod(p["bore_radius"], 4 * (th + p["hub_height"]), "z", (0.0, 0.0, 0.0), segments=24)
    return (wheel + hub) - bore


def _sample_mallet(rng: np.random.Generator) -> dict[str, Any]:
    head = _u(rng, 0.016, 0.022)
    return {
        "head_radius": head,
        "head_length": _u(rng, 2.6 * head, 3.4 * head),
        "handle_radius": _u(rng, 0.25 * head, 0.4 * head),
        "handle_length": _u(rng, 4.0 * head, 5.5 * head),
    }


def _build_mallet(p: dict[str, Any]) -> Manifold:
    rh, lh, rg, lg = p["head_radius"], p["head_length"], p["handle_radius"], p["handle_length"]
    head = _revolve([(0.0, 0.0), (0.9 * rh, 0.0), (rh, 0.1 * rh), (rh, lh - 0.1 * rh), (0.9 * rh, lh), (0.0, lh)])
    head = head.rotate((0.0, 90.0, 0.0)).translate((-lh / 2, 0.0, 0.0))
    handle = _revolve([(0.0, 0.0), (1.3 * rg, 0.0), (rg, 0.15 * lg), (rg, lg), (0.0, lg)], segments=24)
    return head + handle.rotate((180.0, 0.0, 0.0)).translate((0.0, 0.0, 0.5 * rh))


def _sample_pipe_tee(rng: np.random.Generator) -> dict[str, Any]:
    radius = _u(rng, 0.01, 0.016)
    return {
        "radius": radius,
        "run_length": _u(rng, 4.0 * radius, 5.5 * radius),
        "branch_length": _u(rng, 2.0 * radius, 3.0 * radius),
        "wall": _u(rng, 0.15 * radius, 0.25 * radius),
    }


def _build_pipe_tee(p: dict[str, Any]) -> Manifold:
    r, lr, lb, t = p["radius"], p["run_length"], p["branch_length"], p["wall"]
    collar = 0.5 * r
    run = _rod(r, lr, "x", (0.0, 0.0, 0.0), SEGMENTS)
    branch = _rod(r, lb, "z", (0.0, 0.0, lb / 2), SEGMENTS)
    collars = [
        _rod(r + t, collar, "x", (-(lr - collar) / 2, 0.0, 0.0), SEGMENTS),
        _rod(r + t, collar, "x", ((lr - collar) / 2, 0.0, 0.0), SEGMENTS),
        _rod(r + t, collar, "z", (0.0, 0.0, lb - collar / 2), SEGMENTS),
    ]
    bores = [_rod(r - t, 2 * lr, "x", (0.0, 0.0, 0.0), SEGMENTS), _rod(r - t, 2 * lb, "z", (0.0, 0.0, lb), SEGMENTS)]
    return _union([run, branch, *collars]) - _union(bores)


# -- blob: smooth random shapes (EGAD-like) ------------------------------------------------------


def _sample_blob(rng: np.random.Generator) -> dict[str, Any]:
    waves = []
    for k in range(6):
        direction = rng.normal(size=3)
        frequency = rng.uniform(0.3, 1.2) * direction / np.linalg.norm(direction)
        amplitude = rng.uniform(0.08, 0.22) / (1 + 0.5 * k)
        waves.append([round(float(v), DIGITS) for v in (*frequency, amplitude, rng.uniform(0, 2 * math.pi))])
    return {"radius": _u(rng, 0.02, 0.03), "stretch": [_u(rng, 0.75, 1.3) for _ in range(3)], "waves": waves}


def _build_blob(p: dict[str, Any]) -> trimesh.Trimesh:
    waves = np.asarray(p["waves"], dtype=np.float64)

    def radius(d: np.ndarray) -> np.ndarray:
        # A sum of a few low-frequency plane waves over the sphere: smooth, star-shaped, never self-intersecting.
        bumps = waves[:, 3] * np.cos(2 * math.pi * d @ waves[:, :3].T + waves[:, 4])
        return p["radius"] * np.maximum(0.4, 1.0 + bumps.sum(axis=1))

    mesh = _radial_mesh(radius)
    mesh.vertices = mesh.vertices * np.asarray(p["stretch"])
    return mesh


FAMILIES: dict[str, dict[str, Variant]] = {
    "box": {
        "rounded_box": Variant(_sample_rounded_box, _build_rounded_box),
        "prism": Variant(_sample_prism, _build_prism),
        "stepped_block": Variant(_sample_stepped_block, _build_stepped_block),
    },
    "cylinder": {
        "can": Variant(_sample_can, _build_can),
        "bottle": Variant(_sample_bottle, _build_bottle),
        "vase": Variant(_sample_vase, _build_vase),
    },
    "ellipsoid": {
        "ellipsoid": Variant(_sample_ellipsoid, _build_ellipsoid),
        "egg": Variant(_sample_egg, _build_egg),
        "superquadric": Variant(_sample_superquadric, _build_superquadric),
    },
    "torus": {
        "torus": Variant(_sample_torus, _build_torus),
        "ring": Variant(_sample_ring, _build_ring),
        "nut": Variant(_sample_nut, _build_nut),
    },
    "cone": {
        "cone": Variant(_sample_cone, _build_cone),
        "frustum": Variant(_sample_frustum, _build_frustum),
        "pyramid": Variant(_sample_pyramid, _build_pyramid),
    },
    "mug": {
        "mug": Variant(_sample_mug, _build_mug),
        "cup": Variant(_sample_cup, _build_cup),
        "bowl": Variant(_sample_bowl, _build_bowl),
    },
    "bracket": {
        "L": Variant(_sample_bracket, _build_bracket),
        "T": Variant(_sample_bracket, _build_bracket),
        "U": Variant(_sample_bracket, _build_bracket),
    },
    "assembly": {
        "clamp": Variant(_sample_clamp, _build_clamp),
        "gear": Variant(_sample_gear, _build_gear),
        "mallet": Variant(_sample_mallet, _build_mallet),
        "pipe_tee": Variant(_sample_pipe_tee, _build_pipe_tee),
    },
    "blob": {"blob": Variant(_sample_blob, _build_blob)},
}
