"""Procedural objects: seeded, parametric stand-ins for the 3DNet and KIT objects Dex-Net 2.0 trained on.

Each object is an :class:`ObjectRecipe`: a family, a variant within it and a few plain numbers. The
recipe is drawn once from a caller-supplied generator (:func:`sample_recipe`) and recorded in the
catalog; the mesh is a pure function of it (:func:`build_mesh`), so a recipe rebuilds byte-identical
geometry anywhere. :data:`FAMILIES`, at the end of this module, is the whole object mix in one table: each
family's weight, its variants, and every parameter's range; :mod:`workers.objects.shapes` builds each
variant's solid (manifold3d and shapely, :mod:`workers.objects.solid_modelling`); every mesh is one watertight
body of at most a few thousand faces.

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
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple, TypeAlias

import numpy as np
import trimesh

from workers.objects import shapes
from workers.objects.solid_modelling import Solid, as_trimesh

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


class U(NamedTuple):
    """A parameter drawn uniformly in [low, high] and rounded to ``DIGITS``; with ``of``, low and high are multiples
    of that parameter, drawn before it in the same variant (its rounded value)."""

    low: float
    high: float
    of: str | None = None


class Pick(NamedTuple):
    """A parameter drawn as one of ``options``, each equally likely."""

    options: tuple[int, ...]


# A table entry: a range, a list of ranges (drawn in order into a list), or a function of the generator for the
# few parameters no range describes.
Draw: TypeAlias = U | Pick | list[U] | Callable[[np.random.Generator], Any]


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
    return as_trimesh(variant.build(recipe.params))


# -- drawing ---------------------------------------------------------------------------------------


def _uniform(rng: np.random.Generator, low: float, high: float) -> float:
    return round(float(rng.uniform(low, high)), DIGITS)


def _draw(rng: np.random.Generator, draw: Draw, drawn: Mapping[str, Any]) -> Any:
    if isinstance(draw, U):
        if draw.of is None:
            return _uniform(rng, draw.low, draw.high)
        return _uniform(rng, draw.low * drawn[draw.of], draw.high * drawn[draw.of])
    if isinstance(draw, Pick):
        return int(draw.options[int(rng.integers(len(draw.options)))])
    if isinstance(draw, list):
        return [_draw(rng, d, drawn) for d in draw]
    return draw(rng)


def _variant(build: Callable[[dict[str, Any]], Solid], **draws: Draw) -> Variant:
    """A variant whose parameters are ``draws``, drawn in the order given."""

    def sample(rng: np.random.Generator) -> dict[str, Any]:
        params: dict[str, Any] = {}
        for name, draw in draws.items():
            params[name] = _draw(rng, draw, params)
        return params

    return Variant(sample, build)


def _scanned(variant: Variant) -> Variant:
    """The variant as a laser scan would give it: the same solid under a smooth, seeded surface noise."""

    def sample(rng: np.random.Generator) -> dict[str, Any]:
        return {**variant.sample(rng), "scan_noise": _scan_noise(rng)}

    def build(p: dict[str, Any]) -> Solid:
        return shapes.scan_warped(variant.build(p), p["scan_noise"])

    return Variant(sample, build)


def _scan_noise(rng: np.random.Generator) -> list[list[float]]:
    """Six plane waves for :func:`workers.objects.shapes.scan_warped`, each moving points by 0.03-0.45 mm over
    6-25 mm wavelengths; the fractions sum to under 1 / (2π), so the displacement field is a contraction and the
    noisy surface never self-intersects."""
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


def _orange_waves(rng: np.random.Generator) -> list[list[float]]:
    """Four plane waves [fx, fy, fz (cycles per unit direction), amplitude (fraction of the radius), phase] that
    make a sphere slightly lumpy."""
    waves = []
    for _ in range(4):
        direction = rng.normal(size=3)
        frequency = rng.uniform(1.5, 3.0) * direction / np.linalg.norm(direction)
        waves.append(
            [round(float(v), DIGITS) for v in (*frequency, rng.uniform(0.002, 0.006), rng.uniform(0, 2 * math.pi))]
        )
    return waves


def _box_sides(rng: np.random.Generator) -> list[float]:
    """A grocery box's three sides, metres, smallest first: each side's range starts at the one before."""
    small = _uniform(rng, 0.025, 0.07)
    middle = _uniform(rng, max(small, 0.06), 0.14)
    return [small, middle, _uniform(rng, max(middle, 0.1), 0.22)]


def _packet_semi_axes(rng: np.random.Generator) -> list[float]:
    """A packet's half length, half width (a share of the length) and half thickness (of the width), metres."""
    half_length = _uniform(rng, 0.05, 0.1)
    half_width = _uniform(rng, 0.6 * half_length, 0.9 * half_length)
    return [half_length, half_width, _uniform(rng, 0.15 * half_width, 0.3 * half_width)]


def _bottle(radius: tuple[float, float], body: U, shoulder: U, neck_radius: U, neck_height: U) -> Variant:
    """A bottle variant: ``radius`` in metres, the other ranges in multiples of the drawn radius."""
    return _variant(
        shapes.bottle,
        radius=U(*radius),
        body_height=body,
        shoulder_height=shoulder,
        neck_radius=neck_radius,
        neck_height=neck_height,
    )


_CAN = _variant(shapes.can, radius=U(0.02, 0.05), height=U(1.0, 4.0, "radius"), rim=U(0.001, 0.004))

# fmt: off
# The object mix: family → (weight out of 1,500, variants); each variant's parameters in the order they are drawn,
# lengths in metres (U(low, high, "p"): from low to high times the parameter p drawn before it), angles in degrees.
FAMILIES: dict[str, Family] = {
    "bottle": Family(150, {
        "bottle": _bottle((0.025, 0.045), U(2.0, 4.0, "radius"), U(0.6, 1.4, "radius"), U(0.3, 0.5, "radius"),
                          U(0.4, 1.2, "radius")),
        "wine_bottle": _bottle((0.035, 0.045), U(3.0, 4.5, "radius"), U(0.8, 1.4, "radius"), U(0.3, 0.4, "radius"),
                               U(2.0, 2.8, "radius")),
        "carton": _variant(shapes.carton, width=U(0.06, 0.095), depth=U(0.6, 1.0, "width"),
                           height=U(1.4, 2.6, "width"), gable=U(0.15, 0.3, "width")),
    }),
    "mug": Family(140, {
        "mug": _variant(shapes.mug, radius=U(0.03, 0.045), height=U(1.7, 2.6, "radius"), wall=U(0.003, 0.006),
                        handle_radius=U(0.25, 0.33, "height"), handle_thickness=U(1.2, 2.0, "wall")),
        "cup": _variant(shapes.cup, top_radius=U(0.03, 0.042), bottom_radius=U(0.65, 0.85, "top_radius"),
                        height=U(1.6, 2.6, "top_radius"), wall=U(0.002, 0.004)),
        "wine_glass": _variant(shapes.wine_glass, radius=U(0.035, 0.045), bowl_height=U(1.0, 1.4, "radius"),
                               stem_height=U(0.8, 1.5, "radius"), stem_radius=U(0.1, 0.15, "radius"),
                               foot_radius=U(0.7, 0.9, "radius"), wall=U(0.002, 0.003)),
    }),
    "can": Family(80, {
        "can": _CAN,
        "toilet_roll": _variant(shapes.toilet_roll, outer_radius=U(0.045, 0.06), inner_radius=U(0.018, 0.023),
                                height=U(0.095, 0.11)),
    }),
    "kitchenware": Family(150, {
        "bowl": _variant(shapes.bowl, radius=U(0.05, 0.09), height=U(0.45, 0.8, "radius"),
                         foot_radius=U(0.35, 0.5, "radius"), wall=U(0.003, 0.005)),
        "plate": _variant(shapes.plate, radius=U(0.09, 0.13), rim_height=U(0.012, 0.025),
                          foot_radius=U(0.55, 0.7, "radius"), thickness=U(0.003, 0.005)),
        "pan": _variant(shapes.pan, radius=U(0.09, 0.13), height=U(0.3, 0.45, "radius"), wall=U(0.003, 0.005),
                        handle_length=U(1.2, 1.6, "radius"), handle_radius=U(0.008, 0.012)),
        "vase": _variant(shapes.vase, radius=U(0.03, 0.06), height=U(2.0, 5.0, "radius"), bulge=U(0.15, 0.35),
                         waves=U(0.8, 1.6), phase=U(0.0, math.pi)),
    }),
    "tool": Family(200, {
        "hammer": _variant(shapes.hammer, handle_length=U(0.25, 0.33), handle_radius=U(0.011, 0.016),
                           head_length=U(0.09, 0.13), head_size=U(0.022, 0.03)),
        "screwdriver": _variant(shapes.screwdriver, handle_length=U(0.08, 0.12), handle_radius=U(0.011, 0.017),
                                shaft_length=U(0.07, 0.15), shaft_radius=U(0.0025, 0.004)),
        "wrench": _variant(shapes.wrench, length=U(0.11, 0.16), width=U(0.12, 0.16, "length"),
                           thickness=U(0.009, 0.012), jaw_angle=U(10.0, 20.0)),
        "pliers": _variant(shapes.pliers, length=U(0.14, 0.2), jaw_length=U(0.22, 0.3, "length"),
                           spread=U(0.25, 0.35, "length"), grip_width=U(0.012, 0.016), thickness=U(0.008, 0.012)),
        "spatula": _variant(shapes.spatula, handle_length=U(0.13, 0.18), handle_radius=U(0.008, 0.012),
                            blade_length=U(0.07, 0.1), blade_width=U(0.055, 0.08), thickness=U(0.002, 0.003),
                            slots=Pick((0, 1, 2, 3))),
        "mallet": _variant(shapes.mallet, head_radius=U(0.016, 0.03), head_length=U(2.6, 3.4, "head_radius"),
                           handle_radius=U(0.25, 0.4, "head_radius"), handle_length=U(5.0, 8.0, "head_radius")),
        "clamp": _variant(shapes.clamp, width=U(0.045, 0.065), height=U(1.0, 1.3, "width"),
                          frame=U(0.18, 0.25, "width"), depth=U(0.35, 0.5, "width"),
                          screw_radius=U(0.045, 0.07, "width")),
    }),
    "utensil": Family(100, {
        "spoon": _variant(shapes.spoon, length=U(0.15, 0.2), bowl_length=U(0.3, 0.36, "length"),
                          bowl_width=U(0.2, 0.25, "length"), handle_width=U(0.06, 0.08, "length"),
                          thickness=U(0.002, 0.003), depth=U(0.008, 0.012), rise=U(0.01, 0.02)),
        "fork": _variant(shapes.fork, length=U(0.17, 0.2), head_length=U(0.25, 0.3, "length"),
                         head_width=U(0.12, 0.15, "length"), tines=Pick((3, 4)),
                         handle_width=U(0.06, 0.08, "length"), thickness=U(0.002, 0.003), curl=U(0.004, 0.008),
                         rise=U(0.01, 0.02)),
        "knife": _variant(shapes.knife, length=U(0.2, 0.24), blade_length=U(0.5, 0.6, "length"),
                          blade_width=U(0.08, 0.12, "length"), blade_thickness=U(0.002, 0.003),
                          handle_width=U(0.07, 0.09, "length"), handle_thickness=U(0.012, 0.016)),
    }),
    "toy": Family(120, {
        "figure": _variant(shapes.figure, height=U(0.08, 0.15), girth=U(0.22, 0.3), head=U(0.09, 0.12),
                           arm_angles=[U(10.0, 100.0), U(10.0, 100.0)], leg_spread=U(0.0, 20.0)),
        "animal": _variant(shapes.animal, body_length=U(0.08, 0.15), body_radius=U(0.16, 0.22, "body_length"),
                           leg_length=U(0.3, 0.55, "body_length"), neck_angle=U(20.0, 60.0)),
    }),
    "vehicle": Family(140, {
        "car": _variant(shapes.car, length=U(0.1, 0.16), width=U(0.4, 0.5, "length"),
                        body_height=U(0.18, 0.25, "length"), cabin_length=U(0.3, 0.6, "length"),
                        cabin_height=U(0.15, 0.25, "length"), wheel_radius=U(0.12, 0.16, "length")),
        "airplane": _variant(shapes.airplane, length=U(0.12, 0.2), fuselage_radius=U(0.05, 0.07, "length"),
                             span=U(0.8, 1.1, "length"), chord=U(0.18, 0.25, "length"), sweep=U(0.0, 0.15, "length"),
                             fin_height=U(0.12, 0.2, "length")),
        "boat": _variant(shapes.boat, length=U(0.1, 0.18), beam=U(0.3, 0.4, "length"), depth=U(0.12, 0.2, "length"),
                         cabin_length=U(0.25, 0.45, "length"), cabin_height=U(0.3, 0.6), mast=Pick((0, 1))),
    }),
    "furniture": Family(120, {
        "chair": _variant(shapes.chair, width=U(0.04, 0.05), depth=U(0.9, 1.1, "width"),
                          seat_height=U(0.9, 1.1, "width"), seat_thickness=U(0.08, 0.12, "width"),
                          leg=U(0.06, 0.1, "width"), back_height=U(0.8, 1.2, "width")),
        "table": _variant(shapes.table, length=U(0.08, 0.14), width=U(0.5, 0.9, "length"),
                          height=U(0.5, 0.7, "length"), top_thickness=U(0.03, 0.05, "length"),
                          leg=U(0.04, 0.06, "length")),
        "stool": _variant(shapes.stool, radius=U(0.015, 0.02), seat_thickness=U(0.15, 0.25, "radius"),
                          height=U(2.2, 3.0, "radius"), legs=Pick((3, 4)), leg_radius=U(0.08, 0.12, "radius"),
                          splay=U(0.9, 1.15, "radius")),
    }),
    "electronics": Family(90, {
        "phone": _variant(shapes.phone, length=U(0.13, 0.16), width=U(0.45, 0.5, "length"),
                          thickness=U(0.007, 0.011), edge=U(0.3, 0.48)),
        "remote": _variant(shapes.remote, length=U(0.14, 0.2), width=U(0.25, 0.35, "length"),
                           thickness=U(0.35, 0.5, "width"), rows=Pick((3, 4, 5)), columns=Pick((2, 3))),
        "mouse": _variant(shapes.mouse, length=U(0.09, 0.12), width=U(0.5, 0.62, "length"),
                          height=U(0.3, 0.4, "length")),
    }),
    "fruit": Family(81, {
        "apple": _variant(shapes.apple, radius=U(0.035, 0.045), height=U(1.7, 2.0, "radius"),
                          dimple=U(0.1, 0.2, "radius"), taper=U(0.0, 0.12), stem_length=U(0.2, 0.35, "radius")),
        "banana": _variant(shapes.banana, arc_radius=U(0.1, 0.14), arc_angle=U(60.0, 90.0), radius=U(0.016, 0.02)),
        "pear": _variant(shapes.pear, radius=U(0.028, 0.038), height=U(2.3, 2.9, "radius"), top_ratio=U(0.45, 0.6),
                         stem_length=U(0.15, 0.3, "radius")),
        "orange": _variant(shapes.orange, waves=_orange_waves, radius=U(0.035, 0.045), oblate=U(0.88, 0.97)),
    }),
    # KIT-like scans: each solid under a seeded surface noise (its scan_noise, drawn after the rest).
    "grocery": Family(129, {
        "box": _scanned(_variant(shapes.grocery_box, size=_box_sides, corner_radius=U(0.001, 0.004))),
        "bottle": _scanned(_bottle((0.025, 0.04), U(2.0, 4.0, "radius"), U(0.5, 1.2, "radius"),
                                   U(0.35, 0.6, "radius"), U(0.3, 0.8, "radius"))),
        "can": _scanned(_CAN),
        "packet": _scanned(_variant(shapes.packet, semi_axes=_packet_semi_axes,
                                    exponents=[U(0.5, 0.8), U(0.3, 0.5)])),
    }),
}
# fmt: on
