"""Procedural objects: seeded, parametric stand-ins for the 3DNet and KIT objects Dex-Net 2.0 trained on.

Each object is an :class:`ObjectRecipe`: a family, a variant within it and a few plain numbers. The
recipe is drawn once from a caller-supplied generator (:func:`sample_recipe`) and recorded in the
catalog; the mesh is a pure function of it (:func:`build_mesh`), so a recipe rebuilds byte-identical
geometry anywhere. Solid modelling uses manifold3d (revolve, extrude, hull, booleans, warps) and
shapely for 2-D outlines; every mesh is one watertight body of at most a few thousand faces.

Sizes are those of the real things (metres). Mesh preparation scales the smallest bounding-box extent
to 4 cm (Dex-Net's ``obj_scaling_mode min``), so a thin, long object (a wrench, a knife, a phone)
becomes large, as the 3DNet models did; that is faithful, not a bug.

Sources and mapping
-------------------
Dex-Net 2.0 used 1,371 3DNet CAD models and 129 KIT scans (RSS 2017 §IV-A2). 3DNet: Wohlkinger,
Aldoma, Rusu, Vincze, "3DNet: Large-scale object class recognition from CAD models", ICRA 2012; its
model databases are Cat10 (basic household classes), Cat60 (Cat10 plus 50 classes, with subclasses
such as chair / office chair / armchair and car / convertible / pickup / formula car) and Cat200 (adds
classes told apart by colour and size), as its download page says (mirrored in
strands-project/strands_documentation, docs/datasets/three_d_net.rst). The paper's per-class tables
were not found in the sources searched; the Cat10 class folders that public code names are apple,
banana, bottle, hammer, mug, tetra_pak and toilet_paper. KIT: Kasper, Xue, Dillmann, "The KIT object
models database: an object model database for object recognition, localization and manipulation in
service robotics", IJRR 31(8), 2012: laser scans of more than a hundred household objects, mostly
groceries (boxes, bottles, cans, cups, packets); its tables were not found either.

The family weights are model counts out of 1,500 (3DNet-like 1,371, KIT-like 129). Which categories
make up the 3DNet share, and how it splits among them, is our estimate (the sources above name only the
classes in the last column; the rest are household classes of the kind 3DNet collects):

============  ======  ===========================================================  ===========================
family        weight  categories (variants)                                        named by the sources
============  ======  ===========================================================  ===========================
bottle        150     bottle, wine bottle, carton                                  Cat10 bottle, tetra_pak
mug           140     mug, cup, wine glass                                         Cat10 mug
can           80      can, toilet-paper roll                                       Cat10 toilet_paper
kitchenware   150     bowl, plate, pan, vase                                       -
tool          200     hammer, screwdriver, wrench, pliers, spatula, mallet, clamp  Cat10 hammer
utensil       100     spoon, fork, knife                                           -
toy           120     figure (a person of parts), animal                           -
vehicle       140     car, airplane, boat                                          Cat60 car and its subclasses
furniture     120     chair, table, stool                                          Cat60 chair and subclasses
electronics   90      phone, remote control, computer mouse                        -
fruit         81      apple, banana, pear, orange                                  Cat10 apple, banana
grocery       129     box, bottle, can, packet, each with scan-like surface noise  KIT boxes, bottles, cans
============  ======  ===========================================================  ===========================
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple, TypeAlias

import manifold3d
import numpy as np
import shapely
import shapely.affinity
import trimesh
from manifold3d import CrossSection, Manifold
from shapely.geometry import LineString, Point, Polygon, box

# Facets around a full turn: smooth enough for grasp contacts, small enough to keep meshes at ~1-3k faces.
SEGMENTS = 40
# Facets of the spheres that round limbs, handles and corners.
BALL_SEGMENTS = 16
# Parameters are rounded to 0.1 mm (or 1e-4 of a unit) so catalog entries stay readable.
DIGITS = 4
# Triangles a bent sheet and a scanned surface are refined to, about: enough to carry the warp.
BENT_TRIANGLES = 500
SCAN_TRIANGLES = 900

Solid: TypeAlias = Manifold | trimesh.Trimesh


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
    build: Callable[[dict[str, Any]], Solid]


class Family(NamedTuple):
    """A category: its share of the default catalog (models out of 1,500) and its variants."""

    weight: int
    variants: dict[str, Variant]


def object_id_for(index: int) -> str:
    """The catalog id of procedural object ``index``: 'p' and five or more digits."""
    return f"p{index:05d}"


def sample_recipe(index: int, family: str, rng: np.random.Generator) -> ObjectRecipe:
    """Draw the variant and parameters of object ``index`` of ``family`` from ``rng``."""
    if family not in FAMILIES:
        raise ValueError(f"unknown object family '{family}' (known: {', '.join(FAMILIES)})")
    variants = FAMILIES[family].variants
    name = list(variants)[int(rng.integers(len(variants)))]
    params = {"variant": name, **variants[name].sample(rng)}
    return ObjectRecipe(object_id=object_id_for(index), family=family, index=index, params=params)


def build_mesh(recipe: ObjectRecipe) -> trimesh.Trimesh:
    """The recipe's solid as a watertight triangle mesh, float64 vertices in metres."""
    try:
        variant = FAMILIES[recipe.family].variants[recipe.params["variant"]]
    except KeyError:
        raise ValueError(
            f"{recipe.object_id}: unknown family/variant {recipe.family}/{recipe.params.get('variant')}"
        ) from None
    return _as_trimesh(variant.build(recipe.params))


def _as_trimesh(solid: Solid) -> trimesh.Trimesh:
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
    """Revolve a closed counter-clockwise (radius, height) profile about the z axis; points on the axis close it."""
    return CrossSection([np.asarray(profile, dtype=np.float64)]).revolve(segments)


def _section(polygon: Polygon) -> CrossSection:
    rings = [np.asarray(polygon.exterior.coords)[:-1]] + [np.asarray(r.coords)[:-1] for r in polygon.interiors]
    return CrossSection(rings, manifold3d.FillRule.EvenOdd)


def _extrude(polygon: Polygon, height: float) -> Manifold:
    """Extrude a shapely polygon (holes allowed) from z = 0 to z = height."""
    return _section(polygon).extrude(height)


def _slab(polygon: Polygon, thickness: float) -> Manifold:
    """Extrude a shapely polygon symmetrically about z = 0."""
    return _extrude(polygon, thickness).translate((0.0, 0.0, -thickness / 2))


def _rod(radius: float, length: float, axis: str, center: tuple[float, float, float], segments: int = 24) -> Manifold:
    """A cylinder of ``length`` along ``axis`` ('x', 'y' or 'z') centred at ``center``."""
    rod = Manifold.cylinder(length, radius, radius, segments, True)
    turn = {"x": (0.0, 90.0, 0.0), "y": (90.0, 0.0, 0.0), "z": (0.0, 0.0, 0.0)}[axis]
    return rod.rotate(turn).translate(center)


def _box(size: tuple[float, float, float], center: tuple[float, float, float]) -> Manifold:
    return Manifold.cube(size, True).translate(center)


def _ball(radius: float, center: tuple[float, float, float]) -> Manifold:
    return Manifold.sphere(radius, BALL_SEGMENTS).translate(center)


def _limb(a: tuple[float, float, float], b: tuple[float, float, float], ra: float, rb: float) -> Manifold:
    """A round-ended rod from point ``a`` (radius ``ra``) to point ``b`` (radius ``rb``), tapering between."""
    return Manifold.batch_hull([_ball(ra, a), _ball(rb, b)])


def _union(parts: list[Manifold]) -> Manifold:
    return Manifold.batch_boolean(parts, manifold3d.OpType.Add)


def _rounded(polygon: Polygon, radius: float) -> Polygon:
    """Fillet the concave corners by ``radius`` and round the convex ones by half of it."""
    closed = polygon.buffer(radius, quad_segs=4).buffer(-radius, quad_segs=4)
    return closed.buffer(-radius / 2, quad_segs=4).buffer(radius / 2, quad_segs=4)


def _rounded_rect(length: float, width: float, radius: float) -> Polygon:
    """A rectangle centred on the origin, ``length`` along x, with corners rounded by ``radius``."""
    return box(-length / 2 + radius, -width / 2 + radius, length / 2 - radius, width / 2 - radius).buffer(
        radius, quad_segs=4
    )


def _rounded_box(size: tuple[float, float, float], radius: float) -> Manifold:
    """A box of ``size`` centred on the origin with every edge rounded by ``radius``: the hull of 8 balls."""
    half = np.asarray(size) / 2 - radius
    corners = [
        _ball(radius, (sx * half[0], sy * half[1], sz * half[2])) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)
    ]
    return Manifold.batch_hull(corners)


def _shell(
    inner_radius: float, radius: float, base: float, height: float, wall: float, n: int = 10
) -> list[tuple[float, float]]:
    """A rounded open vessel's profile: the outside from (inner_radius, base) up to the rim (radius,
    base + height), then the inside back down to the axis at base + wall. Meant to follow a foot or stem."""
    theta = np.linspace(0.0, math.pi / 2, n)
    outer = [(inner_radius + (radius - inner_radius) * math.sin(a), base + height * (1 - math.cos(a))) for a in theta]
    inner = [((radius - wall) * math.sin(a), base + wall + (height - wall) * (1 - math.cos(a))) for a in theta[::-1]]
    return outer + inner


def _refined(solid: Manifold, triangles: int) -> Manifold:
    """The solid with its edges split to give about ``triangles`` triangles over its surface, so a warp shows."""
    # An equilateral triangle of side s has area 0.433 s².
    step = math.sqrt(solid.surface_area() / (0.433 * triangles))
    return solid.refine_to_length(step)


def _lifted(solid: Manifold, lift: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> Manifold:
    """Shift every point of the solid by ``lift(x, y)`` in z: a vertical shear, which never self-intersects."""

    def warp(v: np.ndarray) -> np.ndarray:
        out = np.array(v, dtype=np.float64)
        out[:, 2] += lift(out[:, 0], out[:, 1])
        return out

    return _refined(solid, BENT_TRIANGLES).warp_batch(warp)


def _radial_mesh(radius_of: Callable[[np.ndarray], np.ndarray], subdivisions: int = 3) -> trimesh.Trimesh:
    """A star-shaped solid: icosphere directions (n, 3) mapped to points at ``radius_of(directions)`` (n,) m."""
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    directions = np.asarray(sphere.vertices, dtype=np.float64)
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    vertices = directions * radius_of(directions)[:, None]
    return trimesh.Trimesh(vertices, np.asarray(sphere.faces), process=False)


def _superquadric_radius(semi_axes: list[float], exponents: list[float]) -> Callable[[np.ndarray], np.ndarray]:
    """The radius along unit directions (n, 3) of the superquadric with ``semi_axes`` (m) and exponents (e1, e2)."""
    a = np.asarray(semi_axes)
    e1, e2 = exponents

    def radius(d: np.ndarray) -> np.ndarray:
        # The inside-outside function is homogeneous of degree 2/e1 in the radius.
        q = np.abs(d / a)
        f = (q[:, 0] ** (2 / e2) + q[:, 1] ** (2 / e2)) ** (e2 / e1) + q[:, 2] ** (2 / e1)
        return f ** (-e1 / 2)

    return radius


# -- bottle: bottles, wine bottles, cartons (tetra pak) ------------------------------------------


def _sample_bottle_shape(
    rng: np.random.Generator,
    radius: tuple[float, float],
    body: tuple[float, float],
    shoulder: tuple[float, float],
    neck_radius: tuple[float, float],
    neck_height: tuple[float, float],
) -> dict[str, Any]:
    """Bottle parameters: ``radius`` in metres, the other ranges in multiples of the drawn radius."""
    r = _u(rng, *radius)
    return {
        "radius": r,
        "body_height": _u(rng, body[0] * r, body[1] * r),
        "shoulder_height": _u(rng, shoulder[0] * r, shoulder[1] * r),
        "neck_radius": _u(rng, neck_radius[0] * r, neck_radius[1] * r),
        "neck_height": _u(rng, neck_height[0] * r, neck_height[1] * r),
    }


def _sample_bottle(rng: np.random.Generator) -> dict[str, Any]:
    return _sample_bottle_shape(rng, (0.025, 0.045), (2.0, 4.0), (0.6, 1.4), (0.3, 0.5), (0.4, 1.2))


def _sample_wine_bottle(rng: np.random.Generator) -> dict[str, Any]:
    return _sample_bottle_shape(rng, (0.035, 0.045), (3.0, 4.5), (0.8, 1.4), (0.3, 0.4), (2.0, 2.8))


def _build_bottle(p: dict[str, Any]) -> Manifold:
    r, hb, hs, rn, hn = p["radius"], p["body_height"], p["shoulder_height"], p["neck_radius"], p["neck_height"]
    profile = [(0.0, 0.0), (r * 0.9, 0.0), (r, 0.1 * r)]
    for t in np.linspace(0.0, 1.0, 9):
        profile.append((float(rn + (r - rn) * math.cos(t * math.pi / 2) ** 1.5), hb + hs * float(t)))
    cap = 1.25 * rn
    top = hb + hs + hn
    profile += [(rn, top - 0.6 * hn), (cap, top - 0.6 * hn), (cap, top), (0.0, top)]
    return _revolve(profile)


def _sample_carton(rng: np.random.Generator) -> dict[str, Any]:
    width = _u(rng, 0.06, 0.095)
    return {
        "width": width,
        "depth": _u(rng, 0.6 * width, 1.0 * width),
        "height": _u(rng, 1.4 * width, 2.6 * width),
        "gable": _u(rng, 0.15 * width, 0.3 * width),
    }


def _build_carton(p: dict[str, Any]) -> Manifold:
    w, d, h, g = p["width"], p["depth"], p["height"], p["gable"]
    # A gable-top carton: the house-shaped outline extruded through the depth, with the sealed fin on the ridge.
    body = _extrude(Polygon([(0, 0), (w, 0), (w, h), (w / 2, h + g), (0, h)]), d)
    fin_t, fin_h = 0.06 * w, 0.12 * w
    fin = _box((fin_t, fin_h + 0.2 * g, d), (w / 2, h + 0.8 * g + (fin_h + 0.2 * g) / 2, d / 2))
    return body + fin


# -- mug: mugs, cups, glasses --------------------------------------------------------------------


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


def _sample_wine_glass(rng: np.random.Generator) -> dict[str, Any]:
    radius = _u(rng, 0.035, 0.045)
    return {
        "radius": radius,
        "bowl_height": _u(rng, 1.0 * radius, 1.4 * radius),
        "stem_height": _u(rng, 0.8 * radius, 1.5 * radius),
        "stem_radius": _u(rng, 0.1 * radius, 0.15 * radius),
        "foot_radius": _u(rng, 0.7 * radius, 0.9 * radius),
        "wall": _u(rng, 0.002, 0.003),
    }


def _build_wine_glass(p: dict[str, Any]) -> Manifold:
    r, hb, hs, rs, rf, t = (
        p["radius"],
        p["bowl_height"],
        p["stem_height"],
        p["stem_radius"],
        p["foot_radius"],
        p["wall"],
    )
    foot = [(0.0, 0.0), (rf, 0.0), (rf, 1.2 * t), (rs, 3.0 * t)]
    return _revolve(foot + _shell(rs, r, hs, hb, t))


# -- can: cans, toilet-paper rolls ---------------------------------------------------------------


def _sample_can(rng: np.random.Generator) -> dict[str, Any]:
    radius = _u(rng, 0.02, 0.05)
    return {"radius": radius, "height": _u(rng, 1.0 * radius, 4.0 * radius), "rim": _u(rng, 0.001, 0.004)}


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


def _sample_toilet_roll(rng: np.random.Generator) -> dict[str, Any]:
    outer = _u(rng, 0.045, 0.06)
    return {"outer_radius": outer, "inner_radius": _u(rng, 0.018, 0.023), "height": _u(rng, 0.095, 0.11)}


def _build_toilet_roll(p: dict[str, Any]) -> Manifold:
    ro, ri, h = p["outer_radius"], p["inner_radius"], p["height"]
    section = _rounded(box(ri, -h / 2, ro, h / 2), 0.1 * (ro - ri))
    return _section(section).revolve(SEGMENTS)


# -- kitchenware: bowls, plates, pans, vases -----------------------------------------------------


def _sample_bowl(rng: np.random.Generator) -> dict[str, Any]:
    radius = _u(rng, 0.05, 0.09)
    return {
        "radius": radius,
        "height": _u(rng, 0.45 * radius, 0.8 * radius),
        "foot_radius": _u(rng, 0.35 * radius, 0.5 * radius),
        "wall": _u(rng, 0.003, 0.005),
    }


def _build_bowl(p: dict[str, Any]) -> Manifold:
    r, h, rf, t = p["radius"], p["height"], p["foot_radius"], p["wall"]
    foot = 0.1 * h
    return _revolve([(0.0, 0.0), (rf, 0.0), *_shell(rf, r, foot, h - foot, t)])


def _sample_plate(rng: np.random.Generator) -> dict[str, Any]:
    radius = _u(rng, 0.09, 0.13)
    return {
        "radius": radius,
        "rim_height": _u(rng, 0.012, 0.025),
        "foot_radius": _u(rng, 0.55 * radius, 0.7 * radius),
        "thickness": _u(rng, 0.003, 0.005),
    }


def _build_plate(p: dict[str, Any]) -> Manifold:
    r, h, rf, t = p["radius"], p["rim_height"], p["foot_radius"], p["thickness"]
    foot = 0.003
    # The flat well on a low foot, then the rim rising to the edge, its top surface parallel to its underside.
    profile = [(0.0, 0.0), (rf, 0.0), (rf, foot), (r, h), (r - 1.5 * t, h), (rf - t, foot + t), (0.0, foot + t)]
    return _revolve(profile)


def _sample_pan(rng: np.random.Generator) -> dict[str, Any]:
    radius = _u(rng, 0.09, 0.13)
    return {
        "radius": radius,
        "height": _u(rng, 0.3 * radius, 0.45 * radius),
        "wall": _u(rng, 0.003, 0.005),
        "handle_length": _u(rng, 1.2 * radius, 1.6 * radius),
        "handle_radius": _u(rng, 0.008, 0.012),
    }


def _build_pan(p: dict[str, Any]) -> Manifold:
    r, h, t, lh, rh = p["radius"], p["height"], p["wall"], p["handle_length"], p["handle_radius"]
    body = _revolve([(0.0, 0.0), *_shell(0.75 * r, r, 0.0, h, t)])
    # The handle's ball end reaches half a wall into the rim: fused to it, not poking into the pan.
    start = r + rh - t / 2
    handle = _limb((start, 0.0, 0.85 * h), (start + lh, 0.0, 0.85 * h + 0.15 * lh), rh, 0.8 * rh)
    return body + handle


def _sample_vase(rng: np.random.Generator) -> dict[str, Any]:
    radius = _u(rng, 0.03, 0.06)
    return {
        "radius": radius,
        "height": _u(rng, 2.0 * radius, 5.0 * radius),
        "bulge": _u(rng, 0.15, 0.35),
        "waves": _u(rng, 0.8, 1.6),
        "phase": _u(rng, 0.0, math.pi),
    }


def _build_vase(p: dict[str, Any]) -> Manifold:
    r, h = p["radius"], p["height"]
    z = np.linspace(0.0, h, 14)
    radius = r * (1.0 + p["bulge"] * np.sin(2 * math.pi * p["waves"] * z / h + p["phase"]))
    return _revolve([(0.0, 0.0), *zip(radius.tolist(), z.tolist(), strict=True), (0.0, h)])


# -- tool: hammers, screwdrivers, wrenches, pliers, spatulas, mallets, clamps --------------------


def _sample_hammer(rng: np.random.Generator) -> dict[str, Any]:
    return {
        "handle_length": _u(rng, 0.25, 0.33),
        "handle_radius": _u(rng, 0.011, 0.016),
        "head_length": _u(rng, 0.09, 0.13),
        "head_size": _u(rng, 0.022, 0.03),
    }


def _build_hammer(p: dict[str, Any]) -> Manifold:
    lh, rh, lk, s = p["handle_length"], p["handle_radius"], p["head_length"], p["head_size"]
    top = lh - s / 2
    handle = _limb((0.0, 0.0, rh), (0.0, 0.0, top), 1.15 * rh, 0.9 * rh)
    # A square striking face at -x, the head tapering to a flat peen at +x.
    face = _box((0.3 * lk, s, s), (-0.35 * lk, 0.0, top))
    peen = _box((0.02 * lk, 0.9 * s, 0.35 * s), (0.49 * lk, 0.0, top))
    return handle + Manifold.batch_hull([face, peen])


def _sample_screwdriver(rng: np.random.Generator) -> dict[str, Any]:
    return {
        "handle_length": _u(rng, 0.08, 0.12),
        "handle_radius": _u(rng, 0.011, 0.017),
        "shaft_length": _u(rng, 0.07, 0.15),
        "shaft_radius": _u(rng, 0.0025, 0.004),
    }


def _build_screwdriver(p: dict[str, Any]) -> Manifold:
    lh, rh, ls, rs = p["handle_length"], p["handle_radius"], p["shaft_length"], p["shaft_radius"]
    handle = _revolve(
        [
            (0.0, 0.0),
            (0.8 * rh, 0.0),
            (rh, 0.1 * lh),
            (1.05 * rh, 0.5 * lh),
            (0.85 * rh, 0.9 * lh),
            (0.55 * rh, lh),
            (0.0, lh),
        ]
    )
    tip = lh + ls
    shaft = _rod(rs, ls - 3 * rs + 0.01, "z", (0.0, 0.0, (lh - 0.01 + tip - 3 * rs) / 2), segments=16)
    # The flat blade: the round shaft hulled down to a thin edge.
    blade = Manifold.batch_hull(
        [_rod(rs, 1e-3, "z", (0.0, 0.0, tip - 3 * rs), segments=16), _box((2 * rs, 0.5 * rs, 1e-3), (0.0, 0.0, tip))]
    )
    return _union([handle, shaft, blade])


def _sample_wrench(rng: np.random.Generator) -> dict[str, Any]:
    length = _u(rng, 0.11, 0.16)
    return {
        "length": length,
        "width": _u(rng, 0.12 * length, 0.16 * length),
        "thickness": _u(rng, 0.009, 0.012),
        "jaw_angle": _u(rng, 10.0, 20.0),
    }


def _build_wrench(p: dict[str, Any]) -> Manifold:
    length, w, t = p["length"], p["width"], p["thickness"]
    open_r, ring_r = 1.25 * w, 1.0 * w
    handle = _rounded_rect(length, w, 0.3 * w)
    # An open jaw at -x (a slot cut into a round head, tilted like a real spanner's) and a ring at +x.
    slot = shapely.affinity.rotate(box(-3 * open_r, -0.4 * open_r, 0.0, 0.4 * open_r), p["jaw_angle"], origin=(0, 0))
    jaw = Point(0, 0).buffer(open_r, 16).difference(slot).difference(Point(0, 0).buffer(0.4 * open_r, 12))
    ring = Point(0, 0).buffer(ring_r, 16).difference(Point(0, 0).buffer(0.55 * ring_r, 6))
    outline = shapely.union_all(
        [handle, shapely.affinity.translate(jaw, -length / 2), shapely.affinity.translate(ring, length / 2)]
    )
    return _slab(outline.simplify(1e-5), t)


def _sample_pliers(rng: np.random.Generator) -> dict[str, Any]:
    length = _u(rng, 0.14, 0.2)
    return {
        "length": length,
        "jaw_length": _u(rng, 0.22 * length, 0.3 * length),
        "spread": _u(rng, 0.25 * length, 0.35 * length),
        "grip_width": _u(rng, 0.012, 0.016),
        "thickness": _u(rng, 0.008, 0.012),
    }


def _build_pliers(p: dict[str, Any]) -> Manifold:
    length, lj, spread, wg, t = p["length"], p["jaw_length"], p["spread"], p["grip_width"], p["thickness"]
    reach = length - lj
    # The pivot at the origin, the closed jaws tapering to -x, the two grips diverging to +x.
    grips = [LineString([(0, 0), (reach - wg / 2, s * spread / 2 - s * wg / 2)]).buffer(wg / 2, 8) for s in (-1, 1)]
    jaws = Polygon([(0.3 * wg, -0.9 * wg), (0.3 * wg, 0.9 * wg), (-lj, 0.2 * wg), (-lj, -0.2 * wg)])
    outline = shapely.union_all([*grips, jaws, Point(0, 0).buffer(1.1 * wg, 12)])
    return _slab(outline.simplify(1e-5), t)


def _sample_spatula(rng: np.random.Generator) -> dict[str, Any]:
    return {
        "handle_length": _u(rng, 0.13, 0.18),
        "handle_radius": _u(rng, 0.008, 0.012),
        "blade_length": _u(rng, 0.07, 0.1),
        "blade_width": _u(rng, 0.055, 0.08),
        "thickness": _u(rng, 0.002, 0.003),
        "slots": int(rng.integers(0, 4)),
    }


def _build_spatula(p: dict[str, Any]) -> Manifold:
    lh, rh, lb, wb, t = p["handle_length"], p["handle_radius"], p["blade_length"], p["blade_width"], p["thickness"]
    neck = 0.3 * lb
    blade = shapely.affinity.translate(_rounded_rect(lb, wb, 0.12 * wb), -neck - lb / 2)
    slot = _rounded_rect(0.6 * lb, 0.08 * wb, 0.035 * wb)
    # Slots along the blade, evenly spaced across it.
    ys = [wb * ((k + 1) / (p["slots"] + 1) - 0.5) for k in range(p["slots"])]
    blade = blade.difference(shapely.union_all([shapely.affinity.translate(slot, -neck - lb / 2, y) for y in ys]))
    neck_outline = Polygon(
        [(rh, -0.6 * rh), (rh, 0.6 * rh), (-neck - 0.1 * lb, 0.3 * wb), (-neck - 0.1 * lb, -0.3 * wb)]
    )
    sheet = _slab(shapely.union_all([blade, neck_outline]), t)
    handle = _limb((0.0, 0.0, 0.0), (lh, 0.0, 0.0), 0.8 * rh, rh)
    return sheet + handle


def _sample_mallet(rng: np.random.Generator) -> dict[str, Any]:
    head = _u(rng, 0.016, 0.03)
    return {
        "head_radius": head,
        "head_length": _u(rng, 2.6 * head, 3.4 * head),
        "handle_radius": _u(rng, 0.25 * head, 0.4 * head),
        "handle_length": _u(rng, 5.0 * head, 8.0 * head),
    }


def _build_mallet(p: dict[str, Any]) -> Manifold:
    rh, lh, rg, lg = p["head_radius"], p["head_length"], p["handle_radius"], p["handle_length"]
    head = _revolve([(0.0, 0.0), (0.9 * rh, 0.0), (rh, 0.1 * rh), (rh, lh - 0.1 * rh), (0.9 * rh, lh), (0.0, lh)])
    head = head.rotate((0.0, 90.0, 0.0)).translate((-lh / 2, 0.0, 0.0))
    handle = _revolve([(0.0, 0.0), (1.3 * rg, 0.0), (rg, 0.15 * lg), (rg, lg), (0.0, lg)], segments=24)
    return head + handle.rotate((180.0, 0.0, 0.0)).translate((0.0, 0.0, 0.5 * rh))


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


# -- utensil: spoons, forks, knives --------------------------------------------------------------


def _handle_outline(start: float, end: float, neck_width: float, end_width: float) -> Polygon:
    """A flat handle along x from ``start`` to ``end``, widening from ``neck_width`` to a rounded end."""
    x1 = end - end_width / 2
    taper = Polygon([(start, -neck_width / 2), (x1, -end_width / 2), (x1, end_width / 2), (start, neck_width / 2)])
    return shapely.union_all([taper, Point(x1, 0).buffer(end_width / 2, 8)])


def _ramp(x: np.ndarray, start: float, end: float) -> np.ndarray:
    """0 before ``start``, rising quadratically to 1 at ``end``."""
    return np.clip((x - start) / (end - start), 0.0, 1.0) ** 2


def _sample_spoon(rng: np.random.Generator) -> dict[str, Any]:
    length = _u(rng, 0.15, 0.2)
    return {
        "length": length,
        "bowl_length": _u(rng, 0.3 * length, 0.36 * length),
        "bowl_width": _u(rng, 0.2 * length, 0.25 * length),
        "handle_width": _u(rng, 0.06 * length, 0.08 * length),
        "thickness": _u(rng, 0.002, 0.003),
        "depth": _u(rng, 0.008, 0.012),
        "rise": _u(rng, 0.01, 0.02),
    }


def _build_spoon(p: dict[str, Any]) -> Manifold:
    length, lb, wb, t, depth, rise = (
        p["length"],
        p["bowl_length"],
        p["bowl_width"],
        p["thickness"],
        p["depth"],
        p["rise"],
    )
    bowl = shapely.affinity.scale(Point(0, 0).buffer(1.0, 16), lb / 2, wb / 2).buffer(0)
    bowl = shapely.affinity.translate(bowl, lb / 2)
    outline = shapely.union_all([bowl, _handle_outline(0.8 * lb, length, 0.03 * length, p["handle_width"])])

    def lift(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        # A paraboloid dip for the bowl and the handle rising away from it.
        dip = np.maximum(0.0, 1.0 - ((x - lb / 2) / (lb / 2)) ** 2 - (y / (wb / 2)) ** 2)
        return -depth * dip + rise * _ramp(x, lb, length)

    return _lifted(_slab(outline, t), lift)


def _sample_fork(rng: np.random.Generator) -> dict[str, Any]:
    length = _u(rng, 0.17, 0.2)
    return {
        "length": length,
        "head_length": _u(rng, 0.25 * length, 0.3 * length),
        "head_width": _u(rng, 0.12 * length, 0.15 * length),
        "tines": _choice(rng, (3, 4)),
        "handle_width": _u(rng, 0.06 * length, 0.08 * length),
        "thickness": _u(rng, 0.002, 0.003),
        "curl": _u(rng, 0.004, 0.008),
        "rise": _u(rng, 0.01, 0.02),
    }


def _build_fork(p: dict[str, Any]) -> Manifold:
    length, lh, wh, n, t = p["length"], p["head_length"], p["head_width"], p["tines"], p["thickness"]
    gap = 0.35 * wh / n
    slots = [box(-lh, -wh / 2 + k * wh / n - gap / 2, 0.6 * lh, -wh / 2 + k * wh / n + gap / 2) for k in range(1, n)]
    head = box(0, -wh / 2, lh, wh / 2).difference(shapely.union_all(slots))
    neck_end = lh + 0.2 * length
    neck = Polygon([(0.95 * lh, -wh / 2), (neck_end, -0.015 * length), (neck_end, 0.015 * length), (0.95 * lh, wh / 2)])
    handle = _handle_outline(neck_end, length, 0.03 * length, p["handle_width"])
    outline = _rounded(shapely.union_all([head, neck, handle]), 0.2 * gap)

    def lift(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        # The tines curl down, the handle rises.
        return -p["curl"] * (1.0 - _ramp(x, 0.0, lh) ** 0.5) ** 2 + p["rise"] * _ramp(x, neck_end, length)

    return _lifted(_slab(outline, t), lift)


def _sample_knife(rng: np.random.Generator) -> dict[str, Any]:
    length = _u(rng, 0.2, 0.24)
    return {
        "length": length,
        "blade_length": _u(rng, 0.5 * length, 0.6 * length),
        "blade_width": _u(rng, 0.08 * length, 0.12 * length),
        "blade_thickness": _u(rng, 0.002, 0.003),
        "handle_width": _u(rng, 0.07 * length, 0.09 * length),
        "handle_thickness": _u(rng, 0.012, 0.016),
    }


def _build_knife(p: dict[str, Any]) -> Manifold:
    length, lb, wb = p["length"], p["blade_length"], p["blade_width"]
    wh, th = p["handle_width"], p["handle_thickness"]
    # The point at x = 0 on the straight spine (+y), the edge curving down to the heel.
    blade = Polygon([(0, wb / 2), (lb, wb / 2), (lb, -wb / 2), (0.5 * lb, -wb / 2), (0.2 * lb, -0.25 * wb)])
    handle_length = length - lb + 0.01
    handle = _rounded_box((handle_length, wh, th), 0.45 * min(wh, th))
    return _slab(blade, p["blade_thickness"]) + handle.translate((lb - 0.01 + handle_length / 2, (wb - wh) / 2, 0.0))


# -- toy: figures and animals made of parts ------------------------------------------------------


def _sample_figure(rng: np.random.Generator) -> dict[str, Any]:
    return {
        "height": _u(rng, 0.08, 0.15),
        "girth": _u(rng, 0.22, 0.3),
        "head": _u(rng, 0.09, 0.12),
        "arm_angles": [_u(rng, 10.0, 100.0), _u(rng, 10.0, 100.0)],
        "leg_spread": _u(rng, 0.0, 20.0),
    }


def _build_figure(p: dict[str, Any]) -> Manifold:
    h = p["height"]
    girth, head = p["girth"] * h, p["head"] * h
    depth = 0.55 * girth
    torso = _rounded_box((girth, depth, 0.33 * h), 0.2 * depth).translate((0.0, 0.0, 0.615 * h))
    parts = [torso, _ball(head, (0.0, 0.0, 0.78 * h + 0.9 * head))]
    spread = math.radians(p["leg_spread"])
    for side, angle in zip((-1, 1), p["arm_angles"], strict=True):
        hip = (side * 0.25 * girth, 0.0, 0.5 * h)
        foot = (side * (0.25 * girth + 0.45 * h * math.sin(spread)), 0.0, 0.05 * h)
        parts.append(_limb(hip, foot, 0.05 * h, 0.045 * h))
        shoulder = (side * 0.42 * girth, 0.0, 0.74 * h)
        a = math.radians(angle)
        hand = (shoulder[0] + side * 0.32 * h * math.sin(a), 0.0, shoulder[2] - 0.32 * h * math.cos(a))
        parts.append(_limb(shoulder, hand, 0.04 * h, 0.035 * h))
    return _union(parts)


def _sample_animal(rng: np.random.Generator) -> dict[str, Any]:
    length = _u(rng, 0.08, 0.15)
    return {
        "body_length": length,
        "body_radius": _u(rng, 0.16 * length, 0.22 * length),
        "leg_length": _u(rng, 0.3 * length, 0.55 * length),
        "neck_angle": _u(rng, 20.0, 60.0),
    }


def _build_animal(p: dict[str, Any]) -> Manifold:
    lb, rb, ll = p["body_length"], p["body_radius"], p["leg_length"]
    z = ll + 0.5 * rb
    front, back = lb / 2 - rb, -lb / 2 + rb
    parts = [_limb((back, 0.0, z), (front, 0.0, z), rb, 0.9 * rb)]
    rl = 0.3 * rb
    for x in (front - 0.3 * rb, back + 0.3 * rb):
        for side in (-1, 1):
            parts.append(_limb((x, side * 0.5 * rb, z), (x, side * 0.5 * rb, rl), rl, 0.85 * rl))
    a = math.radians(p["neck_angle"])
    head = (front + 0.3 * lb * math.cos(a), 0.0, z + 0.3 * lb * math.sin(a))
    parts.append(_limb((front, 0.0, z), head, 0.45 * rb, 0.45 * rb))
    parts.append(_limb(head, (head[0] + 0.6 * rb, 0.0, head[2] - 0.1 * rb), 0.6 * rb, 0.35 * rb))
    parts.append(_limb((back, 0.0, z), (-lb / 2 - 0.2 * lb, 0.0, z + 0.15 * lb), 0.15 * rb, 0.08 * rb))
    return _union(parts)


# -- vehicle: cars, airplanes, boats made of parts -----------------------------------------------


def _sample_car(rng: np.random.Generator) -> dict[str, Any]:
    length = _u(rng, 0.1, 0.16)
    return {
        "length": length,
        "width": _u(rng, 0.4 * length, 0.5 * length),
        "body_height": _u(rng, 0.18 * length, 0.25 * length),
        "cabin_length": _u(rng, 0.3 * length, 0.6 * length),
        "cabin_height": _u(rng, 0.15 * length, 0.25 * length),
        "wheel_radius": _u(rng, 0.12 * length, 0.16 * length),
    }


def _build_car(p: dict[str, Any]) -> Manifold:
    length, w, hb, lc, hc, rw = (
        p[k] for k in ("length", "width", "body_height", "cabin_length", "cabin_height", "wheel_radius")
    )
    floor = 0.6 * rw
    top = floor + hb
    body = _rounded_box((length, w, hb), 0.2 * hb).translate((0.0, 0.0, floor + hb / 2))
    # The cabin narrows to its roof: the hull of a wide base plate and a shorter roof plate.
    cabin = Manifold.batch_hull(
        [
            _box((lc, 0.9 * w, 0.002), (-0.05 * length, 0.0, top - 0.001)),
            _box((0.6 * lc, 0.8 * w, 0.002), (-0.1 * lc, 0.0, top + hc)),
        ]
    )
    wheels = [
        _rod(rw, 0.18 * w, "y", (sx * 0.32 * length, sy * 0.45 * w, rw), SEGMENTS) for sx in (-1, 1) for sy in (-1, 1)
    ]
    return _union([body, cabin, *wheels])


def _wing(root_x: float, root_chord: float, span: float, sweep: float) -> Polygon:
    """A swept, tapered pair of wings in the xy plane: leading edge at ``root_x`` on the centre line."""
    tip_chord = 0.4 * root_chord
    return Polygon(
        [
            (root_x, 0.0),
            (root_x - sweep, span / 2),
            (root_x - sweep - tip_chord, span / 2),
            (root_x - root_chord, 0.0),
            (root_x - sweep - tip_chord, -span / 2),
            (root_x - sweep, -span / 2),
        ]
    )


def _sample_airplane(rng: np.random.Generator) -> dict[str, Any]:
    length = _u(rng, 0.12, 0.2)
    return {
        "length": length,
        "fuselage_radius": _u(rng, 0.05 * length, 0.07 * length),
        "span": _u(rng, 0.8 * length, 1.1 * length),
        "chord": _u(rng, 0.18 * length, 0.25 * length),
        "sweep": _u(rng, 0.0, 0.15 * length),
        "fin_height": _u(rng, 0.12 * length, 0.2 * length),
    }


def _build_airplane(p: dict[str, Any]) -> Manifold:
    length, rf, span, chord, sweep, fin = (
        p[k] for k in ("length", "fuselage_radius", "span", "chord", "sweep", "fin_height")
    )
    t = 0.4 * rf
    fuselage = _limb((-length / 2 + rf, 0.0, 0.0), (length / 2 - rf, 0.0, 0.0), 0.5 * rf, rf)
    wings = _slab(_wing(0.15 * length, chord, span, sweep), t).translate((0.0, 0.0, -0.3 * rf))
    tail = _slab(_wing(-0.32 * length, 0.35 * chord, 0.35 * span, 0.3 * sweep), 0.7 * t)
    x0 = -length / 2 + 0.5 * rf
    fin_outline = Polygon([(x0, 0.0), (x0 + 0.17 * length, 0.0), (x0 + 0.06 * length, fin), (x0, fin)])
    fin_solid = _slab(fin_outline, 0.7 * t).rotate((90.0, 0.0, 0.0))
    return _union([fuselage, wings, tail, fin_solid])


def _sample_boat(rng: np.random.Generator) -> dict[str, Any]:
    length = _u(rng, 0.1, 0.18)
    return {
        "length": length,
        "beam": _u(rng, 0.3 * length, 0.4 * length),
        "depth": _u(rng, 0.12 * length, 0.2 * length),
        "cabin_length": _u(rng, 0.25 * length, 0.45 * length),
        "cabin_height": _u(rng, 0.3, 0.6),
        "mast": int(rng.integers(2)),
    }


def _build_boat(p: dict[str, Any]) -> Manifold:
    length, beam, depth, lc = p["length"], p["beam"], p["depth"], p["cabin_length"]
    deck = _rounded(
        Polygon(
            [
                (-length / 2, -beam / 2),
                (0.2 * length, -beam / 2),
                (length / 2, 0),
                (0.2 * length, beam / 2),
                (-length / 2, beam / 2),
            ]
        ),
        0.1 * beam,
    )
    keel = shapely.affinity.scale(deck, 0.8, 0.45, origin=(0, 0))
    hull = Manifold.batch_hull([_extrude(deck, 0.002).translate((0.0, 0.0, depth - 0.002)), _extrude(keel, 0.002)])
    hc = p["cabin_height"] * depth
    cabin = _rounded_box((lc, 0.6 * beam, hc), 0.15 * min(hc, 0.6 * beam)).translate(
        (-0.1 * length, 0.0, depth + hc / 2 - 0.002)
    )
    parts = [hull, cabin]
    if p["mast"]:
        parts.append(_rod(0.012 * length, 0.8 * length, "z", (0.05 * length, 0.0, depth + 0.4 * length - 0.005), 16))
    return _union(parts)


# -- furniture: chairs, tables, stools -----------------------------------------------------------


def _legs(width: float, depth: float, height: float, leg: float) -> list[Manifold]:
    """Four square legs of side ``leg`` from the floor to ``height`` at the corners of a width × depth top."""
    return [
        _box((leg, leg, height), (sx * (width - leg) / 2, sy * (depth - leg) / 2, height / 2))
        for sx in (-1, 1)
        for sy in (-1, 1)
    ]


def _sample_chair(rng: np.random.Generator) -> dict[str, Any]:
    width = _u(rng, 0.04, 0.05)
    return {
        "width": width,
        "depth": _u(rng, 0.9 * width, 1.1 * width),
        "seat_height": _u(rng, 0.9 * width, 1.1 * width),
        "seat_thickness": _u(rng, 0.08 * width, 0.12 * width),
        "leg": _u(rng, 0.06 * width, 0.1 * width),
        "back_height": _u(rng, 0.8 * width, 1.2 * width),
    }


def _build_chair(p: dict[str, Any]) -> Manifold:
    w, d, hs, ts, leg, hb = (p[k] for k in ("width", "depth", "seat_height", "seat_thickness", "leg", "back_height"))
    seat = _box((w, d, ts), (0.0, 0.0, hs - ts / 2))
    back = _box((w, 0.08 * w, hb + ts), (0.0, -d / 2 + 0.04 * w, hs - ts + (hb + ts) / 2))
    return _union([seat, back, *_legs(w, d, hs, leg)])


def _sample_table(rng: np.random.Generator) -> dict[str, Any]:
    length = _u(rng, 0.08, 0.14)
    return {
        "length": length,
        "width": _u(rng, 0.5 * length, 0.9 * length),
        "height": _u(rng, 0.5 * length, 0.7 * length),
        "top_thickness": _u(rng, 0.03 * length, 0.05 * length),
        "leg": _u(rng, 0.04 * length, 0.06 * length),
    }


def _build_table(p: dict[str, Any]) -> Manifold:
    length, w, h, t, leg = (p[k] for k in ("length", "width", "height", "top_thickness", "leg"))
    top = _box((length, w, t), (0.0, 0.0, h - t / 2))
    return _union([top, *_legs(0.94 * length, 0.94 * w, h, leg)])


def _sample_stool(rng: np.random.Generator) -> dict[str, Any]:
    radius = _u(rng, 0.015, 0.02)
    return {
        "radius": radius,
        "seat_thickness": _u(rng, 0.15 * radius, 0.25 * radius),
        "height": _u(rng, 2.2 * radius, 3.0 * radius),
        "legs": _choice(rng, (3, 4)),
        "leg_radius": _u(rng, 0.08 * radius, 0.12 * radius),
        "splay": _u(rng, 0.9 * radius, 1.15 * radius),
    }


def _build_stool(p: dict[str, Any]) -> Manifold:
    r, ts, h, n, rl, splay = (p[k] for k in ("radius", "seat_thickness", "height", "legs", "leg_radius", "splay"))
    seat = _rod(r, ts, "z", (0.0, 0.0, h - ts / 2), SEGMENTS)
    angles = [2 * math.pi * k / n for k in range(n)]
    legs = [
        _limb(
            (0.6 * r * math.cos(a), 0.6 * r * math.sin(a), h - ts / 2),
            (splay * math.cos(a), splay * math.sin(a), rl),
            rl,
            rl,
        )
        for a in angles
    ]
    return _union([seat, *legs])


# -- electronics: phones, remote controls, mice --------------------------------------------------


def _sample_phone(rng: np.random.Generator) -> dict[str, Any]:
    length = _u(rng, 0.13, 0.16)
    return {
        "length": length,
        "width": _u(rng, 0.45 * length, 0.5 * length),
        "thickness": _u(rng, 0.007, 0.011),
        "edge": _u(rng, 0.3, 0.48),
    }


def _build_phone(p: dict[str, Any]) -> Manifold:
    length, w, t = p["length"], p["width"], p["thickness"]
    body = _rounded_box((length, w, t), p["edge"] * t)
    bump = _rounded_box((0.22 * w, 0.22 * w, 0.003), 0.001).translate((length / 2 - 0.17 * w, w / 2 - 0.17 * w, -t / 2))
    return body + bump


def _sample_remote(rng: np.random.Generator) -> dict[str, Any]:
    length = _u(rng, 0.14, 0.2)
    width = _u(rng, 0.25 * length, 0.35 * length)
    return {
        "length": length,
        "width": width,
        "thickness": _u(rng, 0.35 * width, 0.5 * width),
        "rows": _choice(rng, (3, 4, 5)),
        "columns": _choice(rng, (2, 3)),
    }


def _build_remote(p: dict[str, Any]) -> Manifold:
    length, w, t, rows, cols = p["length"], p["width"], p["thickness"], p["rows"], p["columns"]
    xs = np.linspace(-0.1 * length, 0.35 * length, rows)
    ys = np.linspace(-0.25 * w, 0.25 * w, cols)
    radius = min(0.08 * w, 0.3 * float(xs[1] - xs[0]), 0.3 * float(ys[1] - ys[0]))
    # Buttons half sunk into the top face.
    buttons = [_rod(radius, 0.3 * t, "z", (float(x), float(y), t / 2), 16) for x in xs for y in ys]
    return _union([_rounded_box((length, w, t), 0.3 * t), *buttons])


def _sample_mouse(rng: np.random.Generator) -> dict[str, Any]:
    length = _u(rng, 0.09, 0.12)
    return {
        "length": length,
        "width": _u(rng, 0.5 * length, 0.62 * length),
        "height": _u(rng, 0.3 * length, 0.4 * length),
    }


def _build_mouse(p: dict[str, Any]) -> Manifold:
    length, w, h = p["length"], p["width"], p["height"]
    # A high palm rest at the back, a lower, narrower front; the flat underside at z = 0.
    back = Manifold.sphere(1.0, 32).scale((0.3 * length, w / 2, h)).translate((-0.2 * length, 0.0, 0.0))
    front = Manifold.sphere(1.0, 32).scale((0.3 * length, 0.42 * w, 0.7 * h)).translate((0.2 * length, 0.0, 0.0))
    return Manifold.batch_hull([back, front]).trim_by_plane((0.0, 0.0, 1.0), 0.0)


# -- fruit: apples, bananas, pears, oranges ------------------------------------------------------


def _sample_apple(rng: np.random.Generator) -> dict[str, Any]:
    radius = _u(rng, 0.035, 0.045)
    return {
        "radius": radius,
        "height": _u(rng, 1.7 * radius, 2.0 * radius),
        "dimple": _u(rng, 0.1 * radius, 0.2 * radius),
        "taper": _u(rng, 0.0, 0.12),
        "stem_length": _u(rng, 0.2 * radius, 0.35 * radius),
    }


def _build_apple(p: dict[str, Any]) -> Manifold:
    r, h, dimple, taper = p["radius"], p["height"], p["dimple"], p["taper"]
    theta = np.linspace(0.0, math.pi, 21)
    # Wider at the top; both poles pulled in (the top more) for the stem and calyx hollows.
    radius = r * np.sin(theta) * (1 - taper * np.cos(theta))
    radius[[0, -1]] = 0.0
    z = -h / 2 * np.cos(theta) + dimple * (
        0.6 * np.exp(-((theta / 0.45) ** 2)) - np.exp(-(((math.pi - theta) / 0.45) ** 2))
    )
    body = _revolve(list(zip(radius.tolist(), z.tolist(), strict=True)))
    top = float(z[-1])
    stem = _rod(0.04 * r, p["stem_length"] + 0.15 * r, "z", (0.0, 0.0, top + (p["stem_length"] - 0.15 * r) / 2), 12)
    return body + stem


def _sample_banana(rng: np.random.Generator) -> dict[str, Any]:
    return {"arc_radius": _u(rng, 0.1, 0.14), "arc_angle": _u(rng, 60.0, 90.0), "radius": _u(rng, 0.016, 0.02)}


def _build_banana(p: dict[str, Any]) -> Manifold:
    rc, rb = p["arc_radius"], p["radius"]
    n = 8
    phi = np.radians(np.linspace(-p["arc_angle"] / 2, p["arc_angle"] / 2, n + 1))
    points = [(rc * math.sin(a), 0.0, rc * (1 - math.cos(a))) for a in phi]
    # Thickest in the middle, tapering to both tips; a thin stalk carries on from the last tip.
    radii = [rb * (0.45 + 0.55 * math.sin(math.pi * k / n)) for k in range(n + 1)]
    parts = [_limb(points[k], points[k + 1], radii[k], radii[k + 1]) for k in range(n)]
    a = float(phi[-1])
    stalk_end = (points[-1][0] + 0.12 * rc * math.cos(a), 0.0, points[-1][2] + 0.12 * rc * math.sin(a))
    parts.append(_limb(points[-1], stalk_end, 0.3 * rb, 0.25 * rb))
    return _union(parts)


def _sample_pear(rng: np.random.Generator) -> dict[str, Any]:
    radius = _u(rng, 0.028, 0.038)
    return {
        "radius": radius,
        "height": _u(rng, 2.3 * radius, 2.9 * radius),
        "top_ratio": _u(rng, 0.45, 0.6),
        "stem_length": _u(rng, 0.15 * radius, 0.3 * radius),
    }


def _build_pear(p: dict[str, Any]) -> Manifold:
    r, h = p["radius"], p["height"]
    t = np.linspace(0.0, 1.0, 25)
    # An elliptical profile whose radius narrows smoothly (a smoothstep) from the bulb to the neck.
    step = np.clip((t - 0.3) / 0.45, 0.0, 1.0)
    narrowing = 1.0 - (1.0 - p["top_ratio"]) * step * step * (3 - 2 * step)
    radius = 2 * r * np.sqrt(t * (1 - t)) * narrowing
    radius[[0, -1]] = 0.0
    body = _revolve(list(zip(radius.tolist(), (h * t).tolist(), strict=True)))
    stem = _rod(0.05 * r, p["stem_length"] + 0.2 * r, "z", (0.0, 0.0, h + (p["stem_length"] - 0.2 * r) / 2), 12)
    return body + stem


def _sample_orange(rng: np.random.Generator) -> dict[str, Any]:
    waves = []
    for _ in range(4):
        direction = rng.normal(size=3)
        frequency = rng.uniform(1.5, 3.0) * direction / np.linalg.norm(direction)
        waves.append(
            [round(float(v), DIGITS) for v in (*frequency, rng.uniform(0.002, 0.006), rng.uniform(0, 2 * math.pi))]
        )
    return {"radius": _u(rng, 0.035, 0.045), "oblate": _u(rng, 0.88, 0.97), "waves": waves}


def _build_orange(p: dict[str, Any]) -> trimesh.Trimesh:
    waves = np.asarray(p["waves"], dtype=np.float64)

    def radius(d: np.ndarray) -> np.ndarray:
        # A slightly lumpy sphere: a few low-frequency plane waves over the directions.
        bumps = waves[:, 3] * np.cos(2 * math.pi * d @ waves[:, :3].T + waves[:, 4])
        return p["radius"] * (1.0 + bumps.sum(axis=1))

    mesh = _radial_mesh(radius)
    mesh.vertices = mesh.vertices * np.array([1.0, 1.0, p["oblate"]])
    return mesh


# -- grocery: KIT-like scans of boxes, bottles, cans and packets ---------------------------------


def _sample_scan_noise(rng: np.random.Generator) -> list[list[float]]:
    """Six plane waves [fx, fy, fz (cycles/m), nx, ny, nz (unit displacement direction), fraction, phase].

    A wave displaces by ``fraction / |f|`` m (0.03-0.45 mm over 6-25 mm wavelengths); the fractions sum to
    under 1 / (2π), so the displacement field is a contraction and the noisy surface never self-intersects.
    """
    waves = []
    for _ in range(6):
        axis = rng.normal(size=3)
        frequency = axis / np.linalg.norm(axis) / rng.uniform(0.006, 0.025)
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        waves.append(
            [
                round(float(v), DIGITS)
                for v in (*frequency, *direction, rng.uniform(0.005, 0.018), rng.uniform(0, 2 * math.pi))
            ]
        )
    return waves


def _scan_displacement(vertices: np.ndarray, waves: list[list[float]]) -> np.ndarray:
    """The noise displacement (n, 3) m at ``vertices`` (n, 3) m for waves from :func:`_sample_scan_noise`."""
    w = np.asarray(waves, dtype=np.float64)
    frequency, direction, fraction, phase = w[:, 0:3], w[:, 3:6], w[:, 6], w[:, 7]
    amplitude = fraction / np.linalg.norm(frequency, axis=1)
    return (amplitude * np.sin(2 * math.pi * vertices @ frequency.T + phase)) @ direction


def _scanned(variant: Variant) -> Variant:
    """The variant as a laser scan would give it: the same solid under a smooth, seeded surface noise."""

    def sample(rng: np.random.Generator) -> dict[str, Any]:
        return {**variant.sample(rng), "scan_noise": _sample_scan_noise(rng)}

    def build(p: dict[str, Any]) -> Solid:
        solid = variant.build(p)
        if isinstance(solid, trimesh.Trimesh):
            return trimesh.Trimesh(
                solid.vertices + _scan_displacement(solid.vertices, p["scan_noise"]), solid.faces, process=False
            )
        return _refined(solid, SCAN_TRIANGLES).warp_batch(lambda v: v + _scan_displacement(v, p["scan_noise"]))

    return Variant(sample, build)


def _sample_grocery_box(rng: np.random.Generator) -> dict[str, Any]:
    small = _u(rng, 0.025, 0.07)
    middle = _u(rng, max(small, 0.06), 0.14)
    return {"size": [small, middle, _u(rng, max(middle, 0.1), 0.22)], "corner_radius": _u(rng, 0.001, 0.004)}


def _build_grocery_box(p: dict[str, Any]) -> Manifold:
    return _rounded_box(tuple(p["size"]), p["corner_radius"])


def _sample_grocery_bottle(rng: np.random.Generator) -> dict[str, Any]:
    return _sample_bottle_shape(rng, (0.025, 0.04), (2.0, 4.0), (0.5, 1.2), (0.35, 0.6), (0.3, 0.8))


def _sample_packet(rng: np.random.Generator) -> dict[str, Any]:
    half_length = _u(rng, 0.05, 0.1)
    half_width = _u(rng, 0.6 * half_length, 0.9 * half_length)
    return {
        "semi_axes": [half_length, half_width, _u(rng, 0.15 * half_width, 0.3 * half_width)],
        "exponents": [_u(rng, 0.5, 0.8), _u(rng, 0.3, 0.5)],
    }


def _build_packet(p: dict[str, Any]) -> trimesh.Trimesh:
    # A pouch: nearly rectangular outline (small in-plane exponent), lens-shaped through its thickness.
    return _radial_mesh(_superquadric_radius(p["semi_axes"], p["exponents"]))


FAMILIES: dict[str, Family] = {
    "bottle": Family(
        150,
        {
            "bottle": Variant(_sample_bottle, _build_bottle),
            "wine_bottle": Variant(_sample_wine_bottle, _build_bottle),
            "carton": Variant(_sample_carton, _build_carton),
        },
    ),
    "mug": Family(
        140,
        {
            "mug": Variant(_sample_mug, _build_mug),
            "cup": Variant(_sample_cup, _build_cup),
            "wine_glass": Variant(_sample_wine_glass, _build_wine_glass),
        },
    ),
    "can": Family(
        80, {"can": Variant(_sample_can, _build_can), "toilet_roll": Variant(_sample_toilet_roll, _build_toilet_roll)}
    ),
    "kitchenware": Family(
        150,
        {
            "bowl": Variant(_sample_bowl, _build_bowl),
            "plate": Variant(_sample_plate, _build_plate),
            "pan": Variant(_sample_pan, _build_pan),
            "vase": Variant(_sample_vase, _build_vase),
        },
    ),
    "tool": Family(
        200,
        {
            "hammer": Variant(_sample_hammer, _build_hammer),
            "screwdriver": Variant(_sample_screwdriver, _build_screwdriver),
            "wrench": Variant(_sample_wrench, _build_wrench),
            "pliers": Variant(_sample_pliers, _build_pliers),
            "spatula": Variant(_sample_spatula, _build_spatula),
            "mallet": Variant(_sample_mallet, _build_mallet),
            "clamp": Variant(_sample_clamp, _build_clamp),
        },
    ),
    "utensil": Family(
        100,
        {
            "spoon": Variant(_sample_spoon, _build_spoon),
            "fork": Variant(_sample_fork, _build_fork),
            "knife": Variant(_sample_knife, _build_knife),
        },
    ),
    "toy": Family(
        120, {"figure": Variant(_sample_figure, _build_figure), "animal": Variant(_sample_animal, _build_animal)}
    ),
    "vehicle": Family(
        140,
        {
            "car": Variant(_sample_car, _build_car),
            "airplane": Variant(_sample_airplane, _build_airplane),
            "boat": Variant(_sample_boat, _build_boat),
        },
    ),
    "furniture": Family(
        120,
        {
            "chair": Variant(_sample_chair, _build_chair),
            "table": Variant(_sample_table, _build_table),
            "stool": Variant(_sample_stool, _build_stool),
        },
    ),
    "electronics": Family(
        90,
        {
            "phone": Variant(_sample_phone, _build_phone),
            "remote": Variant(_sample_remote, _build_remote),
            "mouse": Variant(_sample_mouse, _build_mouse),
        },
    ),
    "fruit": Family(
        81,
        {
            "apple": Variant(_sample_apple, _build_apple),
            "banana": Variant(_sample_banana, _build_banana),
            "pear": Variant(_sample_pear, _build_pear),
            "orange": Variant(_sample_orange, _build_orange),
        },
    ),
    "grocery": Family(
        129,
        {
            "box": _scanned(Variant(_sample_grocery_box, _build_grocery_box)),
            "bottle": _scanned(Variant(_sample_grocery_bottle, _build_bottle)),
            "can": _scanned(Variant(_sample_can, _build_can)),
            "packet": _scanned(Variant(_sample_packet, _build_packet)),
        },
    ),
}
