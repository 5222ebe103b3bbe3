"""Procedural objects: every family builds a sound solid, recipes are plain data, seeds reproduce bytes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from factory.objects import plan_catalog
from factory.seeding import rng_for
from factory.spec import OBJECT_FAMILIES, ObjectsSpec
from workers.mesh_prep import prepare_mesh
from workers.procedural import FAMILIES, ObjectRecipe, build_mesh, sample_recipe

VARIANTS = [(family, variant) for family, variants in FAMILIES.items() for variant in variants]


def _recipe_of(family: str, variant: str, index: int = 0) -> ObjectRecipe:
    """The first recipe of ``variant`` drawn for object ``index`` under job seeds 0, 1, 2, …"""
    for seed in range(500):
        recipe = sample_recipe(index, family, rng_for(seed, "object", str(index)))
        if recipe.params["variant"] == variant:
            return recipe
    raise AssertionError(f"variant {family}/{variant} never drawn")


def test_families_are_exactly_the_spec_families() -> None:
    assert tuple(FAMILIES) == OBJECT_FAMILIES


@pytest.mark.parametrize(("family", "variant"), VARIANTS, ids=[f"{f}-{v}" for f, v in VARIANTS])
def test_every_variant_builds_a_sound_solid_of_household_size(family: str, variant: str) -> None:
    mesh = build_mesh(_recipe_of(family, variant))
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0
    assert mesh.body_count == 1
    assert 4 <= len(mesh.faces) <= 6000
    extents = np.sort(mesh.extents)
    assert 0.01 <= extents[0] and extents[-1] <= 0.15  # a few centimetres
    assert extents[-1] / extents[0] <= 3.5  # min-extent scaling to 4 cm keeps it under ~14 cm
    # A solid, not a shell: its volume fills a fair part of its bounding box...
    assert mesh.volume >= 0.03 * np.prod(extents)
    # ...and mesh preparation accepts it as it is.
    prepared = prepare_mesh(mesh, "p", ObjectsSpec())
    assert not [r for r in prepared.repairs if "hull" in r or "filled" in r or "united" in r]


def test_mug_is_hollow_and_has_a_handle() -> None:
    recipe = _recipe_of("mug", "mug")
    p = recipe.params
    mesh = build_mesh(recipe)
    outer = np.pi * p["radius"] ** 2 * p["height"]
    assert mesh.volume < 0.5 * outer  # the cavity is gone
    assert mesh.bounds[1, 0] > p["radius"] + p["handle_thickness"]  # the handle sticks out at +x
    assert mesh.contains([[0.0, 0.0, p["height"] / 2]]).tolist() == [False]  # the centre is air


def test_box_dimensions_match_its_parameters() -> None:
    recipe = _recipe_of("box", "rounded_box")
    assert build_mesh(recipe).extents == pytest.approx(recipe.params["size"], abs=1e-9)


def test_torus_matches_the_analytic_volume() -> None:
    recipe = _recipe_of("torus", "torus")
    big, small = recipe.params["major_radius"], recipe.params["minor_radius"]
    # 20 × 40 facets: the polygonal torus is within 3 % of 2π²Rr².
    assert build_mesh(recipe).volume == pytest.approx(2 * np.pi**2 * big * small**2, rel=0.03)


def test_recipes_are_plain_json_data() -> None:
    for family, variant in VARIANTS:
        params = _recipe_of(family, variant).params
        assert json.loads(json.dumps(params)) == params


def test_same_seed_builds_byte_identical_meshes() -> None:
    for family in FAMILIES:
        a = build_mesh(sample_recipe(3, family, rng_for(42, "object", "3")))
        b = build_mesh(sample_recipe(3, family, rng_for(42, "object", "3")))
        assert a.vertices.tobytes() == b.vertices.tobytes()
        assert a.faces.tobytes() == b.faces.tobytes()


def test_a_recipe_rebuilds_from_its_json_record() -> None:
    recipe = sample_recipe(5, "assembly", rng_for(9, "object", "5"))
    restored = ObjectRecipe(recipe.object_id, recipe.family, recipe.index, json.loads(json.dumps(recipe.params)))
    assert build_mesh(restored).vertices.tobytes() == build_mesh(recipe).vertices.tobytes()


def test_different_seeds_give_different_objects() -> None:
    for family in FAMILIES:
        a = sample_recipe(0, family, rng_for(1, "object", "0"))
        b = sample_recipe(0, family, rng_for(2, "object", "0"))
        assert a.params != b.params


def test_catalog_cycles_through_every_family() -> None:
    recipes = plan_catalog(18, seed=7)
    assert [r.family for r in recipes] == list(OBJECT_FAMILIES) * 2
    assert [r.object_id for r in recipes] == [f"p{i:05d}" for i in range(18)]
    assert [r.index for r in recipes] == list(range(18))


def test_catalog_object_depends_only_on_seed_and_index() -> None:
    assert plan_catalog(4, seed=7)[3] == plan_catalog(18, seed=7)[3]
    assert plan_catalog(4, seed=7)[3] != plan_catalog(4, seed=8)[3]


def test_catalog_restricted_to_some_families() -> None:
    recipes = plan_catalog(5, seed=7, families=["mug", "blob"])
    assert [r.family for r in recipes] == ["mug", "blob", "mug", "blob", "mug"]


def test_unknown_family_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown object family 'chair'"):
        sample_recipe(0, "chair", np.random.Generator(np.random.PCG64(0)))
