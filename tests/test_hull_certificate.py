"""Scenes settle on convex hulls where their contacts prove them exact (SPEC §11a): analytic
cases through the real settle, certificate and CoACD fallback."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from gpnet_datagen.schemas.config import CollisionConfig, SceneConfig
from gpnet_datagen.workers.collision import decompose
from gpnet_datagen.workers.compose import compose_scene
from gpnet_datagen.workers.contact_certificate import certify, surface_distance
from gpnet_datagen.workers.scene_objects import SceneObject
from gpnet_datagen.workers.scene_settle import settle_on_site
from gpnet_datagen.workers.site import site_of

TABLE_Z = 0.5
BOUND = CollisionConfig().max_outward_error
FLOOR = 0.005  # m: the bowl's bottom
BALL = 0.02  # m: the ball's radius


def centred(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    mesh.apply_translation(-mesh.center_mass)
    return mesh


def resting(mesh: trimesh.Trimesh) -> np.ndarray:
    """(1, 4, 4) the mesh upright on the table at the world origin."""
    T = np.eye(4)
    T[2, 3] = TABLE_Z - mesh.bounds[0, 2]
    return T[None]


@pytest.fixture(scope="module")
def bowl() -> trimesh.Trimesh:
    """A 6 cm radius, 4 cm tall bowl with a 1 cm wall and a 5 mm floor."""
    outer = trimesh.creation.cylinder(radius=0.06, height=0.04, sections=48)
    inner = trimesh.creation.cylinder(radius=0.05, height=0.04, sections=48)
    inner.apply_translation([0, 0, FLOOR + 1e-4])
    return centred(outer.difference(inner))


@pytest.fixture(scope="module")
def pieces(bowl: trimesh.Trimesh):
    """The bowl's exact pieces (CoACD, as a scene's fallback makes them)."""
    return decompose(bowl, CollisionConfig(), "bowl")


def ball_in(bowl: trimesh.Trimesh):
    ball = centred(trimesh.creation.icosphere(subdivisions=3, radius=BALL))
    T_bowl = resting(bowl)[0]
    T_ball = np.eye(4)
    T_ball[2, 3] = T_bowl[2, 3] + bowl.bounds[1, 2] + BALL + 0.002  # just above the rim
    first = SceneObject.of_mesh("bowl", bowl, T_bowl[None], np.ones(1))
    return first, SceneObject.of_mesh("ball", ball, np.eye(4)[None], np.ones(1)), T_bowl, T_ball


def test_a_ball_on_a_bowls_hull_fails_and_rests_on_its_floor_with_the_pieces(bowl, pieces):
    first, ball, T_bowl, T_ball = ball_in(bowl)
    config = SceneConfig(region_size=(0.3, 0.3))
    site = site_of(config, TABLE_Z)
    found: list = []
    T, kept, _, _ = settle_on_site([first, ball], np.stack([T_bowl, T_ball]), config, site, found)
    assert kept == [0, 1]
    hull = certify([first, ball], T, site.boxes, found[0], BOUND, config.max_penetration)
    # the ball lies on the hull's lid, 3.5 cm above the bowl's floor: not the bowl
    assert hull.unproven.tolist() == [True, False]
    assert hull.worst[0] > 0.02
    assert T[1, 2, 3] == pytest.approx(TABLE_Z + bowl.extents[2] + BALL, abs=2e-3)
    bodies = pieces
    exact = first.with_pieces(bodies.pieces, bodies.outward_error)
    found = []
    T, kept, _, _ = settle_on_site([exact, ball], np.stack([T_bowl, T_ball]), config, site, found)
    after = certify([exact, ball], T, site.boxes, found[0], BOUND, config.max_penetration)
    assert after.holds and after.worst.max() <= BOUND
    assert T[1, 2, 3] == pytest.approx(TABLE_Z + FLOOR + BALL, abs=1.5e-3)  # on the floor


def test_compose_falls_back_to_the_bowls_pieces_and_records_them(bowl, pieces):
    first, ball, _, _ = ball_in(bowl)
    bodies = pieces
    asked: list[str] = []

    def exact(oid: str) -> SceneObject:
        asked.append(oid)
        assert oid == "bowl"
        return first.with_pieces(bodies.pieces, bodies.outward_error)

    # piled: the ball dropped after the bowl, into the region the bowl stands in
    config = SceneConfig(mode="piled", region_size=(0.13, 0.13), piled_mean=20.0, piled_max=2)
    loads = {"bowl": first, "ball": ball}
    for seed in range(20):
        rng = np.random.default_rng(seed)
        composition = compose_scene(
            ["ball", "bowl"], loads.__getitem__, config, TABLE_Z, rng, exact=exact, bound=BOUND
        )
        if "pieces" in composition.bodies:
            break
    assert "pieces" in composition.bodies, "no draw nested the ball in the bowl"
    assert asked == ["bowl"] * len(asked) and asked
    for oid, body, error in zip(
        composition.object_ids, composition.bodies, composition.contact_errors, strict=True
    ):
        assert body == ("pieces" if oid == "bowl" else "hull")
        assert 0.0 <= error <= BOUND
    assert composition.settles >= 2


def test_a_box_on_a_table_is_proven_by_its_hull_with_no_decomposition():
    box = centred(trimesh.creation.box((0.05, 0.04, 0.03)))
    obj = SceneObject.of_mesh("box", box, resting(box), np.ones(1))

    def exact(oid: str) -> SceneObject:
        raise AssertionError(f"{oid}: a box's hull is the box")

    config = SceneConfig(mode="arranged", arranged_objects=(2, 3), region_size=(0.3, 0.3))
    for seed in range(3):
        composition = compose_scene(
            ["box"], {"box": obj}.__getitem__, config, TABLE_Z, np.random.default_rng(seed),
            exact=exact, bound=BOUND,
        )  # fmt: skip
        assert composition.bodies == ("hull",) * len(composition.object_ids)
        assert composition.settles == 1
        assert max(composition.contact_errors) < 1e-3
        # the box stands on the table, a face down: its centre half its height above
        heights = composition.T_world_object[:, 2, 3] - TABLE_Z
        assert np.all(np.min(np.abs(heights[:, None] - [0.025, 0.02, 0.015]), axis=1) < 1e-3)


def test_surface_distance_is_exact_for_a_coarse_mesh():
    box = trimesh.creation.box((0.1, 0.1, 0.1))  # 8 vertices: the nearest is far from a face
    obj = SceneObject.of_mesh("box", box, np.eye(4)[None], np.ones(1))
    points = np.array([[0.0, 0.0, 0.05], [0.0, 0.0, 0.06], [0.02, 0.01, 0.0]])
    distance = surface_distance(obj, points, BOUND)
    np.testing.assert_allclose(distance, [0.0, 0.01, 0.03], atol=1e-9)
