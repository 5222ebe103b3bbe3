"""Procedural objects: every variant builds a sound solid, recipes are plain data, seeds reproduce bytes, the
catalog follows the category weights, and the shapes have their categories' telling features."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import trimesh

from factory.core.seeding import rng_for
from factory.core.spec import OBJECT_FAMILIES, ObjectsSpec
from factory.generation.objects import plan_catalog
from workers.objects.mesh_prep import prepare_mesh
from workers.objects.procedural import FAMILIES, ObjectRecipe, build_mesh, sample_recipe

VARIANTS = [(family, variant) for family, f in FAMILIES.items() for variant in f.variants]
FACE_BUDGET = 6000
# Mesh preparation scales the smallest extent to 4 cm: this keeps the longest under a metre.
MAX_ASPECT = 25.0


def _recipe_of(family: str, variant: str, index: int = 0) -> ObjectRecipe:
    """The first recipe of ``variant`` drawn for object ``index`` under job seeds 0, 1, 2, …"""
    for seed in range(500):
        recipe = sample_recipe(index, family, rng_for(seed, "object", str(index)))
        if recipe.params["variant"] == variant:
            return recipe
    raise AssertionError(f"variant {family}/{variant} never drawn")


def _width_at(mesh: trimesh.Trimesh, z: float) -> float:
    """The largest horizontal extent of the mesh's cross-section at height ``z``, metres."""
    section = mesh.section(plane_origin=[0.0, 0.0, z], plane_normal=[0.0, 0.0, 1.0])
    return float(np.ptp(section.vertices[:, :2], axis=0).max())


def test_families_are_exactly_the_spec_families() -> None:
    assert tuple(FAMILIES) == OBJECT_FAMILIES
    # 1,371 3DNet-like and 129 KIT-like models, as in Dex-Net 2.0.
    assert sum(f.weight for f in FAMILIES.values()) == 1500 and FAMILIES["grocery"].weight == 129


@pytest.mark.parametrize(("family", "variant"), VARIANTS, ids=[f"{f}-{v}" for f, v in VARIANTS])
def test_every_variant_builds_a_sound_solid(family: str, variant: str) -> None:
    recipe = _recipe_of(family, variant)
    start = time.perf_counter()
    mesh = build_mesh(recipe)
    assert time.perf_counter() - start < 1.0
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0
    assert mesh.body_count == 1
    assert 4 <= len(mesh.faces) <= FACE_BUDGET
    extents = np.sort(mesh.extents)
    assert 0.005 <= extents[0] and extents[-1] <= 0.5  # real household sizes, metres
    assert extents[-1] / extents[0] <= MAX_ASPECT
    # A solid, not a shell: its volume fills a fair part of its bounding box (a spoon's sheet, 2 %)...
    assert mesh.volume >= 0.02 * np.prod(extents)
    # ...and mesh preparation accepts it as it is.
    prepared = prepare_mesh(mesh, "p", ObjectsSpec())
    assert not [r for r in prepared.repairs if "hull" in r or "filled" in r or "united" in r]


@pytest.mark.parametrize(("family", "variant"), VARIANTS, ids=[f"{f}-{v}" for f, v in VARIANTS])
def test_a_recipe_rebuilds_byte_identical_geometry_from_its_json_record(family: str, variant: str) -> None:
    recipe = _recipe_of(family, variant, index=3)
    assert json.loads(json.dumps(recipe.params)) == recipe.params
    restored = ObjectRecipe(recipe.object_id, recipe.family, recipe.index, json.loads(json.dumps(recipe.params)))
    a, b = build_mesh(recipe), build_mesh(restored)
    assert a.vertices.tobytes() == b.vertices.tobytes()
    assert a.faces.tobytes() == b.faces.tobytes()


def test_different_seeds_give_different_objects() -> None:
    for family in FAMILIES:
        a = sample_recipe(0, family, rng_for(1, "object", "0"))
        b = sample_recipe(0, family, rng_for(2, "object", "0"))
        assert a.params != b.params


def test_unknown_family_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown object family 'teapot'"):
        sample_recipe(0, "teapot", np.random.Generator(np.random.PCG64(0)))
    with pytest.raises(ValueError, match="unknown object family 'teapot'"):
        plan_catalog(3, seed=7, families=["mug", "teapot"])


# -- the catalog ---------------------------------------------------------------------------------


def _assert_every_prefix_follows_the_weights(families: list[str], count: int) -> None:
    """Each family's count in each prefix of n objects is within one of n × weight / total."""
    weights = {f: FAMILIES[f].weight for f in families}
    total = sum(weights.values())
    counts = dict.fromkeys(families, 0)
    for n, recipe in enumerate(plan_catalog(count, seed=7, families=families), start=1):
        counts[recipe.family] += 1
        for f in families:
            assert abs(counts[f] - n * weights[f] / total) <= 1, (n, f, counts[f])
    assert sum(counts.values()) == count


def test_the_default_catalog_follows_the_category_weights_on_every_prefix() -> None:
    _assert_every_prefix_follows_the_weights(list(FAMILIES), 1500)


@pytest.mark.parametrize("families", [["mug", "grocery"], ["can", "tool", "fruit"], ["utensil"]])
def test_a_restricted_catalog_follows_the_weights_among_its_families(families: list[str]) -> None:
    _assert_every_prefix_follows_the_weights(families, 300)
    # The filter is a set: the order it is written in does not matter.
    assert plan_catalog(20, seed=7, families=families) == plan_catalog(20, seed=7, families=families[::-1])


def test_a_small_job_is_a_fair_sample_of_the_full_catalog() -> None:
    families = [r.family for r in plan_catalog(30, seed=7)]
    assert sorted(families[:12]) == sorted(FAMILIES)  # one of each family first
    assert families.count("tool") == 4 and families.count("can") == 2  # 30 × 200 / 1500 and 30 × 80 / 1500


def test_catalog_ids_and_indices() -> None:
    recipes = plan_catalog(18, seed=7)
    assert [r.object_id for r in recipes] == [f"p{i:05d}" for i in range(18)]
    assert [r.index for r in recipes] == list(range(18))


def test_catalog_object_depends_only_on_seed_and_index() -> None:
    assert plan_catalog(4, seed=7)[3] == plan_catalog(18, seed=7)[3]
    assert plan_catalog(4, seed=7)[3] != plan_catalog(4, seed=8)[3]


# -- category features ---------------------------------------------------------------------------


@pytest.mark.parametrize("variant", ["bottle", "wine_bottle"])
def test_a_bottle_neck_is_narrower_than_its_body(variant: str) -> None:
    recipe = _recipe_of("bottle", variant)
    p = recipe.params
    mesh = build_mesh(recipe)
    neck_z = p["body_height"] + p["shoulder_height"] + 0.2 * p["neck_height"]
    assert _width_at(mesh, neck_z) < 0.55 * _width_at(mesh, p["body_height"] / 2)


def test_mug_is_hollow_and_has_a_handle() -> None:
    recipe = _recipe_of("mug", "mug")
    p = recipe.params
    mesh = build_mesh(recipe)
    outer = np.pi * p["radius"] ** 2 * p["height"]
    assert mesh.volume < 0.5 * outer  # the cavity is gone
    assert mesh.bounds[1, 0] > p["radius"] + p["handle_thickness"]  # the handle sticks out at +x
    assert mesh.contains([[0.0, 0.0, p["height"] / 2]]).tolist() == [False]  # the centre is air


def test_a_wine_glass_stands_on_a_thin_stem() -> None:
    recipe = _recipe_of("mug", "wine_glass")
    p = recipe.params
    mesh = build_mesh(recipe)
    assert _width_at(mesh, 0.6 * p["stem_height"]) < 0.25 * _width_at(mesh, 0.0005)


def test_a_toilet_roll_has_its_core_hole() -> None:
    recipe = _recipe_of("can", "toilet_roll")
    p = recipe.params
    mesh = build_mesh(recipe)
    assert mesh.contains([[0.0, 0.0, 0.0]]).tolist() == [False]
    annulus = np.pi * (p["outer_radius"] ** 2 - p["inner_radius"] ** 2) * p["height"]
    assert mesh.volume == pytest.approx(annulus, rel=0.03)


def test_a_plate_is_flat() -> None:
    mesh = build_mesh(_recipe_of("kitchenware", "plate"))
    assert mesh.extents[2] < 0.2 * mesh.extents[0]


@pytest.mark.parametrize(
    ("family", "variant"),
    [("tool", v) for v in ("hammer", "screwdriver", "wrench", "pliers", "spatula")]
    + [("utensil", v) for v in ("spoon", "fork", "knife")],
)
def test_hand_tools_and_utensils_are_long_handled(family: str, variant: str) -> None:
    extents = np.sort(build_mesh(_recipe_of(family, variant)).extents)
    assert extents[2] >= 1.8 * extents[1] and extents[2] >= 5.0 * extents[0]


def test_a_hammer_handle_is_long_relative_to_its_width() -> None:
    p = _recipe_of("tool", "hammer").params
    assert p["handle_length"] >= 7 * 2 * p["handle_radius"]
    assert build_mesh(_recipe_of("tool", "hammer")).extents[2] == pytest.approx(p["handle_length"], rel=0.02)


def test_a_spoon_has_a_dished_bowl() -> None:
    recipe = _recipe_of("utensil", "spoon")
    p = recipe.params
    mesh = build_mesh(recipe)
    # The sheet is centred on z = 0 before the dip: the bowl's bottom lies a dip's depth below that.
    assert mesh.bounds[0, 2] == pytest.approx(-p["depth"] - p["thickness"] / 2, abs=5e-4)


def test_a_chair_stands_on_four_thin_legs() -> None:
    recipe = _recipe_of("furniture", "chair")
    p = recipe.params
    mesh = build_mesh(recipe)
    section = mesh.section(plane_origin=[0.0, 0.0, p["seat_height"] / 2], plane_normal=[0.0, 0.0, 1.0])
    assert len(section.entities) == 4
    assert section.to_2D()[0].area == pytest.approx(4 * p["leg"] ** 2, rel=0.01)


def test_a_packet_is_flat() -> None:
    extents = np.sort(build_mesh(_recipe_of("grocery", "packet")).extents)
    assert extents[0] <= 0.35 * extents[1]


def test_grocery_scans_carry_a_small_surface_noise() -> None:
    recipe = _recipe_of("grocery", "box")
    mesh = build_mesh(recipe)
    # Within the noise's amplitude (each wave moves a point by at most fraction / |frequency|) of the ideal box...
    waves = np.asarray(recipe.params["scan_noise"])
    bound = float(np.sum(waves[:, 6] / np.linalg.norm(waves[:, :3], axis=1)))
    assert 0.0 < bound < 3e-3
    assert np.abs(mesh.extents - recipe.params["size"]).max() <= 2 * bound
    # ...but no longer made of flat faces: most face normals are tilted off the box's axes.
    tilt = np.degrees(np.arccos(np.clip(np.abs(mesh.face_normals).max(axis=1), 0.0, 1.0)))
    assert np.mean(tilt > 0.5) > 0.5
