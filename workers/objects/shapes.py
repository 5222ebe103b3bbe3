"""The solids of the procedural variants (:mod:`workers.objects.procedural`), one function per variant.

Each takes a recipe's ``params`` (the names its variant's row of ``procedural.FAMILIES`` draws; lengths in metres,
angles in degrees) and returns one watertight body (:data:`~workers.objects.solid_modelling.Solid`) of at most a
few thousand faces, at the real object's size, resting near z = 0. Each is a pure function of its numbers.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import shapely
import shapely.affinity
import trimesh
from manifold3d import CrossSection, Manifold
from shapely.geometry import LineString, Point, Polygon, box

from workers.objects.solid_modelling import (
    SCAN_TRIANGLES,
    SEGMENTS,
    Solid,
    ball,
    cross_section,
    cuboid,
    extrude,
    lifted,
    limb,
    radial_mesh,
    refined,
    revolve,
    rod,
    rounded,
    rounded_box,
    rounded_rect,
    shell_profile,
    slab,
    superquadric_radius,
    union,
)

# -- bottle: bottles, wine bottles, cartons (tetra pak) ------------------------------------------


def bottle(p: dict[str, Any]) -> Manifold:
    r, hb, hs, rn, hn = p["radius"], p["body_height"], p["shoulder_height"], p["neck_radius"], p["neck_height"]
    profile = [(0.0, 0.0), (r * 0.9, 0.0), (r, 0.1 * r)]
    for t in np.linspace(0.0, 1.0, 9):
        profile.append((float(rn + (r - rn) * math.cos(t * math.pi / 2) ** 1.5), hb + hs * float(t)))
    cap = 1.25 * rn
    top = hb + hs + hn
    profile += [(rn, top - 0.6 * hn), (cap, top - 0.6 * hn), (cap, top), (0.0, top)]
    return revolve(profile)


def carton(p: dict[str, Any]) -> Manifold:
    w, d, h, g = p["width"], p["depth"], p["height"], p["gable"]
    # A gable-top carton: the house-shaped outline extruded through the depth, with the sealed fin on the ridge.
    body = extrude(Polygon([(0, 0), (w, 0), (w, h), (w / 2, h + g), (0, h)]), d)
    fin_t, fin_h = 0.06 * w, 0.12 * w
    fin = cuboid((fin_t, fin_h + 0.2 * g, d), (w / 2, h + 0.8 * g + (fin_h + 0.2 * g) / 2, d / 2))
    return body + fin


# -- mug: mugs, cups, glasses --------------------------------------------------------------------


def mug(p: dict[str, Any]) -> Manifold:
    r, h, t = p["radius"], p["height"], p["wall"]
    body = revolve([(0.0, 0.0), (r - t, 0.0), (r, t), (r, h), (0.0, h)])
    handle = (
        CrossSection.circle(p["handle_thickness"], 16)
        .translate((p["handle_radius"], 0.0))
        .revolve(32)
        .scale((0.8, 1.0, 1.0))
        .rotate((90.0, 0.0, 0.0))
        .translate((r, 0.0, h / 2))
    )
    cavity = revolve([(0.0, 1.5 * t), (r - t, 1.5 * t), (r - t, 2 * h), (0.0, 2 * h)])
    return (body + handle) - cavity


def cup(p: dict[str, Any]) -> Manifold:
    r0, r1, h, t = p["bottom_radius"], p["top_radius"], p["height"], p["wall"]
    lip = 0.6 * t
    profile = [(0.0, 0.0), (r0, 0.0), (r1, h - lip), (r1 + lip, h), (r1 - t, h), (r0 - t, 2 * t), (0.0, 2 * t)]
    return revolve(profile)


def wine_glass(p: dict[str, Any]) -> Manifold:
    r, hb, hs, rs, rf, t = (
        p["radius"],
        p["bowl_height"],
        p["stem_height"],
        p["stem_radius"],
        p["foot_radius"],
        p["wall"],
    )
    foot = [(0.0, 0.0), (rf, 0.0), (rf, 1.2 * t), (rs, 3.0 * t)]
    return revolve(foot + shell_profile(rs, r, hs, hb, t))


# -- can: cans, toilet-paper rolls ---------------------------------------------------------------


def can(p: dict[str, Any]) -> Manifold:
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
    return revolve(profile)


def toilet_roll(p: dict[str, Any]) -> Manifold:
    ro, ri, h = p["outer_radius"], p["inner_radius"], p["height"]
    section = rounded(box(ri, -h / 2, ro, h / 2), 0.1 * (ro - ri))
    return cross_section(section).revolve(SEGMENTS)


# -- kitchenware: bowls, plates, pans, vases -----------------------------------------------------


def bowl(p: dict[str, Any]) -> Manifold:
    r, h, rf, t = p["radius"], p["height"], p["foot_radius"], p["wall"]
    foot = 0.1 * h
    return revolve([(0.0, 0.0), (rf, 0.0), *shell_profile(rf, r, foot, h - foot, t)])


def plate(p: dict[str, Any]) -> Manifold:
    r, h, rf, t = p["radius"], p["rim_height"], p["foot_radius"], p["thickness"]
    foot = 0.003
    # The flat well on a low foot, then the rim rising to the edge, its top surface parallel to its underside.
    profile = [(0.0, 0.0), (rf, 0.0), (rf, foot), (r, h), (r - 1.5 * t, h), (rf - t, foot + t), (0.0, foot + t)]
    return revolve(profile)


def pan(p: dict[str, Any]) -> Manifold:
    r, h, t, lh, rh = p["radius"], p["height"], p["wall"], p["handle_length"], p["handle_radius"]
    body = revolve([(0.0, 0.0), *shell_profile(0.75 * r, r, 0.0, h, t)])
    # The handle's ball end reaches half a wall into the rim: fused to it, not poking into the pan.
    start = r + rh - t / 2
    handle = limb((start, 0.0, 0.85 * h), (start + lh, 0.0, 0.85 * h + 0.15 * lh), rh, 0.8 * rh)
    return body + handle


def vase(p: dict[str, Any]) -> Manifold:
    r, h = p["radius"], p["height"]
    z = np.linspace(0.0, h, 14)
    radius = r * (1.0 + p["bulge"] * np.sin(2 * math.pi * p["waves"] * z / h + p["phase"]))
    return revolve([(0.0, 0.0), *zip(radius.tolist(), z.tolist(), strict=True), (0.0, h)])


# -- tool: hammers, screwdrivers, wrenches, pliers, spatulas, mallets, clamps --------------------


def hammer(p: dict[str, Any]) -> Manifold:
    lh, rh, lk, s = p["handle_length"], p["handle_radius"], p["head_length"], p["head_size"]
    top = lh - s / 2
    handle = limb((0.0, 0.0, rh), (0.0, 0.0, top), 1.15 * rh, 0.9 * rh)
    # A square striking face at -x, the head tapering to a flat peen at +x.
    face = cuboid((0.3 * lk, s, s), (-0.35 * lk, 0.0, top))
    peen = cuboid((0.02 * lk, 0.9 * s, 0.35 * s), (0.49 * lk, 0.0, top))
    return handle + Manifold.batch_hull([face, peen])


def screwdriver(p: dict[str, Any]) -> Manifold:
    lh, rh, ls, rs = p["handle_length"], p["handle_radius"], p["shaft_length"], p["shaft_radius"]
    handle = revolve(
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
    shaft = rod(rs, ls - 3 * rs + 0.01, "z", (0.0, 0.0, (lh - 0.01 + tip - 3 * rs) / 2), segments=16)
    # The flat blade: the round shaft hulled down to a thin edge.
    blade = Manifold.batch_hull(
        [rod(rs, 1e-3, "z", (0.0, 0.0, tip - 3 * rs), segments=16), cuboid((2 * rs, 0.5 * rs, 1e-3), (0.0, 0.0, tip))]
    )
    return union([handle, shaft, blade])


def wrench(p: dict[str, Any]) -> Manifold:
    length, w, t = p["length"], p["width"], p["thickness"]
    open_r, ring_r = 1.25 * w, 1.0 * w
    handle = rounded_rect(length, w, 0.3 * w)
    # An open jaw at -x (a slot cut into a round head, tilted like a real spanner's) and a ring at +x.
    slot = shapely.affinity.rotate(box(-3 * open_r, -0.4 * open_r, 0.0, 0.4 * open_r), p["jaw_angle"], origin=(0, 0))
    jaw = Point(0, 0).buffer(open_r, 16).difference(slot).difference(Point(0, 0).buffer(0.4 * open_r, 12))
    ring = Point(0, 0).buffer(ring_r, 16).difference(Point(0, 0).buffer(0.55 * ring_r, 6))
    outline = shapely.union_all(
        [handle, shapely.affinity.translate(jaw, -length / 2), shapely.affinity.translate(ring, length / 2)]
    )
    return slab(outline.simplify(1e-5), t)


def pliers(p: dict[str, Any]) -> Manifold:
    length, lj, spread, wg, t = p["length"], p["jaw_length"], p["spread"], p["grip_width"], p["thickness"]
    reach = length - lj
    # The pivot at the origin, the closed jaws tapering to -x, the two grips diverging to +x.
    grips = [LineString([(0, 0), (reach - wg / 2, s * spread / 2 - s * wg / 2)]).buffer(wg / 2, 8) for s in (-1, 1)]
    jaws = Polygon([(0.3 * wg, -0.9 * wg), (0.3 * wg, 0.9 * wg), (-lj, 0.2 * wg), (-lj, -0.2 * wg)])
    outline = shapely.union_all([*grips, jaws, Point(0, 0).buffer(1.1 * wg, 12)])
    return slab(outline.simplify(1e-5), t)


def spatula(p: dict[str, Any]) -> Manifold:
    lh, rh, lb, wb, t = p["handle_length"], p["handle_radius"], p["blade_length"], p["blade_width"], p["thickness"]
    neck = 0.3 * lb
    blade = shapely.affinity.translate(rounded_rect(lb, wb, 0.12 * wb), -neck - lb / 2)
    slot = rounded_rect(0.6 * lb, 0.08 * wb, 0.035 * wb)
    # Slots along the blade, evenly spaced across it.
    ys = [wb * ((k + 1) / (p["slots"] + 1) - 0.5) for k in range(p["slots"])]
    blade = blade.difference(shapely.union_all([shapely.affinity.translate(slot, -neck - lb / 2, y) for y in ys]))
    neck_outline = Polygon(
        [(rh, -0.6 * rh), (rh, 0.6 * rh), (-neck - 0.1 * lb, 0.3 * wb), (-neck - 0.1 * lb, -0.3 * wb)]
    )
    sheet = slab(shapely.union_all([blade, neck_outline]), t)
    handle = limb((0.0, 0.0, 0.0), (lh, 0.0, 0.0), 0.8 * rh, rh)
    return sheet + handle


def mallet(p: dict[str, Any]) -> Manifold:
    rh, lh, rg, lg = p["head_radius"], p["head_length"], p["handle_radius"], p["handle_length"]
    head = revolve([(0.0, 0.0), (0.9 * rh, 0.0), (rh, 0.1 * rh), (rh, lh - 0.1 * rh), (0.9 * rh, lh), (0.0, lh)])
    head = head.rotate((0.0, 90.0, 0.0)).translate((-lh / 2, 0.0, 0.0))
    handle = revolve([(0.0, 0.0), (1.3 * rg, 0.0), (rg, 0.15 * lg), (rg, lg), (0.0, lg)], segments=24)
    return head + handle.rotate((180.0, 0.0, 0.0)).translate((0.0, 0.0, 0.5 * rh))


def clamp(p: dict[str, Any]) -> Manifold:
    w, h, f, d, rs = p["width"], p["height"], p["frame"], p["depth"], p["screw_radius"]
    # A C-frame open to +x; the screw comes down through the upper jaw onto a pad, turned by a T-bar.
    frame = extrude(rounded(box(0, 0, w, h).difference(box(f, f, 2 * w, h - f)), 0.35 * f), d)
    x = w - 0.6 * f
    bottom, top = f + 0.35 * (h - 2 * f), 1.2 * h
    screw = rod(rs, top - bottom, "y", (x, (top + bottom) / 2, d / 2), segments=20)
    pad = rod(2.2 * rs, 0.4 * f, "y", (x, bottom, d / 2), segments=24)
    bar = rod(0.8 * rs, 0.7 * w, "z", (x, top, d / 2), segments=16)
    return union([frame, screw, pad, bar])


# -- utensil: spoons, forks, knives --------------------------------------------------------------


def _handle_outline(start: float, end: float, neck_width: float, end_width: float) -> Polygon:
    """A flat handle along x from ``start`` to ``end``, widening from ``neck_width`` to a rounded end."""
    x1 = end - end_width / 2
    taper = Polygon([(start, -neck_width / 2), (x1, -end_width / 2), (x1, end_width / 2), (start, neck_width / 2)])
    return shapely.union_all([taper, Point(x1, 0).buffer(end_width / 2, 8)])


def _ramp(x: np.ndarray, start: float, end: float) -> np.ndarray:
    """0 before ``start``, rising quadratically to 1 at ``end``."""
    return np.clip((x - start) / (end - start), 0.0, 1.0) ** 2


def spoon(p: dict[str, Any]) -> Manifold:
    length, lb, wb, t, depth, rise = (
        p["length"],
        p["bowl_length"],
        p["bowl_width"],
        p["thickness"],
        p["depth"],
        p["rise"],
    )
    cup = shapely.affinity.scale(Point(0, 0).buffer(1.0, 16), lb / 2, wb / 2).buffer(0)
    cup = shapely.affinity.translate(cup, lb / 2)
    outline = shapely.union_all([cup, _handle_outline(0.8 * lb, length, 0.03 * length, p["handle_width"])])

    def lift(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        # A paraboloid dip for the bowl and the handle rising away from it.
        dip = np.maximum(0.0, 1.0 - ((x - lb / 2) / (lb / 2)) ** 2 - (y / (wb / 2)) ** 2)
        return -depth * dip + rise * _ramp(x, lb, length)

    return lifted(slab(outline, t), lift)


def fork(p: dict[str, Any]) -> Manifold:
    length, lh, wh, n, t = p["length"], p["head_length"], p["head_width"], p["tines"], p["thickness"]
    gap = 0.35 * wh / n
    slots = [box(-lh, -wh / 2 + k * wh / n - gap / 2, 0.6 * lh, -wh / 2 + k * wh / n + gap / 2) for k in range(1, n)]
    head = box(0, -wh / 2, lh, wh / 2).difference(shapely.union_all(slots))
    neck_end = lh + 0.2 * length
    neck = Polygon([(0.95 * lh, -wh / 2), (neck_end, -0.015 * length), (neck_end, 0.015 * length), (0.95 * lh, wh / 2)])
    handle = _handle_outline(neck_end, length, 0.03 * length, p["handle_width"])
    outline = rounded(shapely.union_all([head, neck, handle]), 0.2 * gap)

    def lift(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        # The tines curl down, the handle rises.
        return -p["curl"] * (1.0 - _ramp(x, 0.0, lh) ** 0.5) ** 2 + p["rise"] * _ramp(x, neck_end, length)

    return lifted(slab(outline, t), lift)


def knife(p: dict[str, Any]) -> Manifold:
    length, lb, wb = p["length"], p["blade_length"], p["blade_width"]
    wh, th = p["handle_width"], p["handle_thickness"]
    # The point at x = 0 on the straight spine (+y), the edge curving down to the heel.
    blade = Polygon([(0, wb / 2), (lb, wb / 2), (lb, -wb / 2), (0.5 * lb, -wb / 2), (0.2 * lb, -0.25 * wb)])
    handle_length = length - lb + 0.01
    handle = rounded_box((handle_length, wh, th), 0.45 * min(wh, th))
    return slab(blade, p["blade_thickness"]) + handle.translate((lb - 0.01 + handle_length / 2, (wb - wh) / 2, 0.0))


# -- toy: figures and animals made of parts ------------------------------------------------------


def figure(p: dict[str, Any]) -> Manifold:
    h = p["height"]
    girth, head = p["girth"] * h, p["head"] * h
    depth = 0.55 * girth
    torso = rounded_box((girth, depth, 0.33 * h), 0.2 * depth).translate((0.0, 0.0, 0.615 * h))
    parts = [torso, ball(head, (0.0, 0.0, 0.78 * h + 0.9 * head))]
    spread = math.radians(p["leg_spread"])
    for side, angle in zip((-1, 1), p["arm_angles"], strict=True):
        hip = (side * 0.25 * girth, 0.0, 0.5 * h)
        foot = (side * (0.25 * girth + 0.45 * h * math.sin(spread)), 0.0, 0.05 * h)
        parts.append(limb(hip, foot, 0.05 * h, 0.045 * h))
        shoulder = (side * 0.42 * girth, 0.0, 0.74 * h)
        a = math.radians(angle)
        hand = (shoulder[0] + side * 0.32 * h * math.sin(a), 0.0, shoulder[2] - 0.32 * h * math.cos(a))
        parts.append(limb(shoulder, hand, 0.04 * h, 0.035 * h))
    return union(parts)


def animal(p: dict[str, Any]) -> Manifold:
    lb, rb, ll = p["body_length"], p["body_radius"], p["leg_length"]
    z = ll + 0.5 * rb
    front, back = lb / 2 - rb, -lb / 2 + rb
    parts = [limb((back, 0.0, z), (front, 0.0, z), rb, 0.9 * rb)]
    rl = 0.3 * rb
    for x in (front - 0.3 * rb, back + 0.3 * rb):
        for side in (-1, 1):
            parts.append(limb((x, side * 0.5 * rb, z), (x, side * 0.5 * rb, rl), rl, 0.85 * rl))
    a = math.radians(p["neck_angle"])
    head = (front + 0.3 * lb * math.cos(a), 0.0, z + 0.3 * lb * math.sin(a))
    parts.append(limb((front, 0.0, z), head, 0.45 * rb, 0.45 * rb))
    parts.append(limb(head, (head[0] + 0.6 * rb, 0.0, head[2] - 0.1 * rb), 0.6 * rb, 0.35 * rb))
    parts.append(limb((back, 0.0, z), (-lb / 2 - 0.2 * lb, 0.0, z + 0.15 * lb), 0.15 * rb, 0.08 * rb))
    return union(parts)


# -- vehicle: cars, airplanes, boats made of parts -----------------------------------------------


def car(p: dict[str, Any]) -> Manifold:
    length, w, hb, lc, hc, rw = (
        p[k] for k in ("length", "width", "body_height", "cabin_length", "cabin_height", "wheel_radius")
    )
    floor = 0.6 * rw
    top = floor + hb
    body = rounded_box((length, w, hb), 0.2 * hb).translate((0.0, 0.0, floor + hb / 2))
    # The cabin narrows to its roof: the hull of a wide base plate and a shorter roof plate.
    cabin = Manifold.batch_hull(
        [
            cuboid((lc, 0.9 * w, 0.002), (-0.05 * length, 0.0, top - 0.001)),
            cuboid((0.6 * lc, 0.8 * w, 0.002), (-0.1 * lc, 0.0, top + hc)),
        ]
    )
    wheels = [
        rod(rw, 0.18 * w, "y", (sx * 0.32 * length, sy * 0.45 * w, rw), SEGMENTS) for sx in (-1, 1) for sy in (-1, 1)
    ]
    return union([body, cabin, *wheels])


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


def airplane(p: dict[str, Any]) -> Manifold:
    length, rf, span, chord, sweep, fin = (
        p[k] for k in ("length", "fuselage_radius", "span", "chord", "sweep", "fin_height")
    )
    t = 0.4 * rf
    fuselage = limb((-length / 2 + rf, 0.0, 0.0), (length / 2 - rf, 0.0, 0.0), 0.5 * rf, rf)
    wings = slab(_wing(0.15 * length, chord, span, sweep), t).translate((0.0, 0.0, -0.3 * rf))
    tail = slab(_wing(-0.32 * length, 0.35 * chord, 0.35 * span, 0.3 * sweep), 0.7 * t)
    x0 = -length / 2 + 0.5 * rf
    fin_outline = Polygon([(x0, 0.0), (x0 + 0.17 * length, 0.0), (x0 + 0.06 * length, fin), (x0, fin)])
    fin_solid = slab(fin_outline, 0.7 * t).rotate((90.0, 0.0, 0.0))
    return union([fuselage, wings, tail, fin_solid])


def boat(p: dict[str, Any]) -> Manifold:
    length, beam, depth, lc = p["length"], p["beam"], p["depth"], p["cabin_length"]
    deck = rounded(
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
    hull = Manifold.batch_hull([extrude(deck, 0.002).translate((0.0, 0.0, depth - 0.002)), extrude(keel, 0.002)])
    hc = p["cabin_height"] * depth
    cabin = rounded_box((lc, 0.6 * beam, hc), 0.15 * min(hc, 0.6 * beam)).translate(
        (-0.1 * length, 0.0, depth + hc / 2 - 0.002)
    )
    parts = [hull, cabin]
    if p["mast"]:
        parts.append(rod(0.012 * length, 0.8 * length, "z", (0.05 * length, 0.0, depth + 0.4 * length - 0.005), 16))
    return union(parts)


# -- furniture: chairs, tables, stools -----------------------------------------------------------


def _legs(width: float, depth: float, height: float, leg: float) -> list[Manifold]:
    """Four square legs of side ``leg`` from the floor to ``height`` at the corners of a width × depth top."""
    return [
        cuboid((leg, leg, height), (sx * (width - leg) / 2, sy * (depth - leg) / 2, height / 2))
        for sx in (-1, 1)
        for sy in (-1, 1)
    ]


def chair(p: dict[str, Any]) -> Manifold:
    w, d, hs, ts, leg, hb = (p[k] for k in ("width", "depth", "seat_height", "seat_thickness", "leg", "back_height"))
    seat = cuboid((w, d, ts), (0.0, 0.0, hs - ts / 2))
    back = cuboid((w, 0.08 * w, hb + ts), (0.0, -d / 2 + 0.04 * w, hs - ts + (hb + ts) / 2))
    return union([seat, back, *_legs(w, d, hs, leg)])


def table(p: dict[str, Any]) -> Manifold:
    length, w, h, t, leg = (p[k] for k in ("length", "width", "height", "top_thickness", "leg"))
    top = cuboid((length, w, t), (0.0, 0.0, h - t / 2))
    return union([top, *_legs(0.94 * length, 0.94 * w, h, leg)])


def stool(p: dict[str, Any]) -> Manifold:
    r, ts, h, n, rl, splay = (p[k] for k in ("radius", "seat_thickness", "height", "legs", "leg_radius", "splay"))
    seat = rod(r, ts, "z", (0.0, 0.0, h - ts / 2), SEGMENTS)
    angles = [2 * math.pi * k / n for k in range(n)]
    legs = [
        limb(
            (0.6 * r * math.cos(a), 0.6 * r * math.sin(a), h - ts / 2),
            (splay * math.cos(a), splay * math.sin(a), rl),
            rl,
            rl,
        )
        for a in angles
    ]
    return union([seat, *legs])


# -- electronics: phones, remote controls, mice --------------------------------------------------


def phone(p: dict[str, Any]) -> Manifold:
    length, w, t = p["length"], p["width"], p["thickness"]
    body = rounded_box((length, w, t), p["edge"] * t)
    bump = rounded_box((0.22 * w, 0.22 * w, 0.003), 0.001).translate((length / 2 - 0.17 * w, w / 2 - 0.17 * w, -t / 2))
    return body + bump


def remote(p: dict[str, Any]) -> Manifold:
    length, w, t, rows, cols = p["length"], p["width"], p["thickness"], p["rows"], p["columns"]
    xs = np.linspace(-0.1 * length, 0.35 * length, rows)
    ys = np.linspace(-0.25 * w, 0.25 * w, cols)
    radius = min(0.08 * w, 0.3 * float(xs[1] - xs[0]), 0.3 * float(ys[1] - ys[0]))
    # Buttons half sunk into the top face.
    buttons = [rod(radius, 0.3 * t, "z", (float(x), float(y), t / 2), 16) for x in xs for y in ys]
    return union([rounded_box((length, w, t), 0.3 * t), *buttons])


def mouse(p: dict[str, Any]) -> Manifold:
    length, w, h = p["length"], p["width"], p["height"]
    # A high palm rest at the back, a lower, narrower front; the flat underside at z = 0.
    back = Manifold.sphere(1.0, 32).scale((0.3 * length, w / 2, h)).translate((-0.2 * length, 0.0, 0.0))
    front = Manifold.sphere(1.0, 32).scale((0.3 * length, 0.42 * w, 0.7 * h)).translate((0.2 * length, 0.0, 0.0))
    return Manifold.batch_hull([back, front]).trim_by_plane((0.0, 0.0, 1.0), 0.0)


# -- fruit: apples, bananas, pears, oranges ------------------------------------------------------


def apple(p: dict[str, Any]) -> Manifold:
    r, h, dimple, taper = p["radius"], p["height"], p["dimple"], p["taper"]
    theta = np.linspace(0.0, math.pi, 21)
    # Wider at the top; both poles pulled in (the top more) for the stem and calyx hollows.
    radius = r * np.sin(theta) * (1 - taper * np.cos(theta))
    radius[[0, -1]] = 0.0
    z = -h / 2 * np.cos(theta) + dimple * (
        0.6 * np.exp(-((theta / 0.45) ** 2)) - np.exp(-(((math.pi - theta) / 0.45) ** 2))
    )
    body = revolve(list(zip(radius.tolist(), z.tolist(), strict=True)))
    top = float(z[-1])
    stem = rod(0.04 * r, p["stem_length"] + 0.15 * r, "z", (0.0, 0.0, top + (p["stem_length"] - 0.15 * r) / 2), 12)
    return body + stem


def banana(p: dict[str, Any]) -> Manifold:
    rc, rb = p["arc_radius"], p["radius"]
    n = 8
    phi = np.radians(np.linspace(-p["arc_angle"] / 2, p["arc_angle"] / 2, n + 1))
    points = [(rc * math.sin(a), 0.0, rc * (1 - math.cos(a))) for a in phi]
    # Thickest in the middle, tapering to both tips; a thin stalk carries on from the last tip.
    radii = [rb * (0.45 + 0.55 * math.sin(math.pi * k / n)) for k in range(n + 1)]
    parts = [limb(points[k], points[k + 1], radii[k], radii[k + 1]) for k in range(n)]
    a = float(phi[-1])
    stalk_end = (points[-1][0] + 0.12 * rc * math.cos(a), 0.0, points[-1][2] + 0.12 * rc * math.sin(a))
    parts.append(limb(points[-1], stalk_end, 0.3 * rb, 0.25 * rb))
    return union(parts)


def pear(p: dict[str, Any]) -> Manifold:
    r, h = p["radius"], p["height"]
    t = np.linspace(0.0, 1.0, 25)
    # An elliptical profile whose radius narrows smoothly (a smoothstep) from the bulb to the neck.
    step = np.clip((t - 0.3) / 0.45, 0.0, 1.0)
    narrowing = 1.0 - (1.0 - p["top_ratio"]) * step * step * (3 - 2 * step)
    radius = 2 * r * np.sqrt(t * (1 - t)) * narrowing
    radius[[0, -1]] = 0.0
    body = revolve(list(zip(radius.tolist(), (h * t).tolist(), strict=True)))
    stem = rod(0.05 * r, p["stem_length"] + 0.2 * r, "z", (0.0, 0.0, h + (p["stem_length"] - 0.2 * r) / 2), 12)
    return body + stem


def orange(p: dict[str, Any]) -> trimesh.Trimesh:
    waves = np.asarray(p["waves"], dtype=np.float64)

    def radius(d: np.ndarray) -> np.ndarray:
        # A slightly lumpy sphere: a few low-frequency plane waves over the directions.
        bumps = waves[:, 3] * np.cos(2 * math.pi * d @ waves[:, :3].T + waves[:, 4])
        return p["radius"] * (1.0 + bumps.sum(axis=1))

    mesh = radial_mesh(radius)
    mesh.vertices = mesh.vertices * np.array([1.0, 1.0, p["oblate"]])
    return mesh


# -- grocery: KIT-like scans of boxes, bottles, cans and packets ---------------------------------


def scan_warped(solid: Solid, waves: list[list[float]]) -> Solid:
    """The solid as a laser scan would give it: every point moved by the smooth surface noise of ``waves``
    (rows [fx, fy, fz (cycles/m), nx, ny, nz (unit displacement direction), fraction, phase]; a wave moves a point
    by ``fraction / |f|`` m along n), a manifold refined first to about ``SCAN_TRIANGLES`` triangles so the noise
    shows."""
    if isinstance(solid, trimesh.Trimesh):
        return trimesh.Trimesh(solid.vertices + _scan_displacement(solid.vertices, waves), solid.faces, process=False)
    return refined(solid, SCAN_TRIANGLES).warp_batch(lambda v: v + _scan_displacement(v, waves))


def _scan_displacement(vertices: np.ndarray, waves: list[list[float]]) -> np.ndarray:
    """The noise displacement (n, 3) m at ``vertices`` (n, 3) m for the waves of :func:`scan_warped`."""
    w = np.asarray(waves, dtype=np.float64)
    frequency, direction, fraction, phase = w[:, 0:3], w[:, 3:6], w[:, 6], w[:, 7]
    amplitude = fraction / np.linalg.norm(frequency, axis=1)
    return (amplitude * np.sin(2 * math.pi * vertices @ frequency.T + phase)) @ direction


def grocery_box(p: dict[str, Any]) -> Manifold:
    return rounded_box(tuple(p["size"]), p["corner_radius"])


def packet(p: dict[str, Any]) -> trimesh.Trimesh:
    # A pouch: nearly rectangular outline (small in-plane exponent), lens-shaped through its thickness.
    return radial_mesh(superquadric_radius(p["semi_axes"], p["exponents"]))
