"""Scenes settle on convex hulls where their contacts prove them exact (SPEC §11a): analytic
cases through the real settle, certificate and CoACD fallback."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from gpnet_datagen.schemas.config import CollisionConfig, SceneConfig
from gpnet_datagen.schemas.scenes import SceneRecord
from gpnet_datagen.workers.grasps.collision import decompose
from gpnet_datagen.workers.scenes.compose import Composition, compose_scene
from gpnet_datagen.workers.scenes.contact_certificate import certify, surface_distance
from gpnet_datagen.workers.scenes.scene_objects import SceneObject
from gpnet_datagen.workers.scenes.scene_settle import settle_on_site
from gpnet_datagen.workers.scenes.site import site_of

TABLE_Z = 0.5
BOUND = CollisionConfig().max_outward_error
FLOOR = 0.005  # m: the bowl's bottom
BALL = 0.02  # m: the ball's radius
# piled: the ball dropped after the bowl, into the region the bowl stands in
NESTING = SceneConfig(mode="piled", region_size=(0.13, 0.13), piled_mean=20.0, piled_max=2)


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


def test_a_bowl_carrying_a_ball_on_its_hull_is_held_and_the_ball_rests_on_its_floor(bowl):
    """The bowl rests on the table on proven contacts; only the face of its hull that faces up
    (its lid, where the ball lies) is off its surface: it is held still as its exact mesh, the
    ball settles onto the real floor, and the certificate then proves the scene with no
    decomposition."""
    from gpnet_datagen.workers.scenes.compose import _holdable
    from gpnet_datagen.workers.scenes.scene_settle import settle_held

    first, ball, T_bowl, T_ball = ball_in(bowl)
    config = SceneConfig(region_size=(0.3, 0.3))
    site = site_of(config, TABLE_Z)
    found: list = []
    T, _, _, _ = settle_on_site([first, ball], np.stack([T_bowl, T_ball]), config, site, found)
    hull = certify([first, ball], T, site.boxes, found[0], BOUND, config.max_penetration)
    assert hull.worst[0] > 0.02 and hull.under[0] <= BOUND  # the lid faces up
    held = _holdable([first, ball], hull, np.zeros(2, bool), BOUND)
    assert held is not None and held.tolist() == [True, False]
    found = []
    rested, kept, removed, _ = settle_held([first, ball], T, held, config, site, found)
    assert kept == [0, 1] and removed == []
    np.testing.assert_array_equal(rested[0], T[0])  # the bowl did not move
    assert rested[1, 2, 3] == pytest.approx(TABLE_Z + FLOOR + BALL, abs=1e-3)  # on the floor
    after = certify(
        [first, ball], rested, site.boxes, found[0], BOUND, config.max_penetration, held=held
    )
    assert after.holds and after.worst.max() <= BOUND and after.penetration.max() <= 1e-3


def test_a_bowl_resting_on_its_hulls_lid_is_not_held():
    """A bowl upside down on a ball rests on a bridging face of its own hull (a face facing
    down): holding it would leave it in the air, so it is not held (its pieces are asked)."""
    from gpnet_datagen.workers.scenes.compose import _holdable
    from gpnet_datagen.workers.scenes.contact_certificate import Certificate

    box = centred(trimesh.creation.box((0.05, 0.05, 0.05)))
    obj = SceneObject.of_mesh("box", box, resting(box), np.ones(1))
    up = Certificate(np.array([0.02]), np.array([0.0]), np.zeros(1), np.array([True]))
    assert _holdable([obj], up, np.zeros(1, bool), BOUND).tolist() == [True]
    down = Certificate(np.array([0.02]), np.array([0.02]), np.zeros(1), np.array([True]))
    assert _holdable([obj], down, np.zeros(1, bool), BOUND) is None
    # bodies that only reach into each other are redrawn: neither held nor decomposed
    deep = Certificate(np.array([0.0]), np.array([0.0]), np.array([0.004]), np.array([True]))
    assert _holdable([obj], deep, np.zeros(1, bool), BOUND) is None


def test_compose_falls_back_to_the_bowls_pieces_and_records_them(bowl, pieces):
    first, ball, _, _ = ball_in(bowl)
    bodies = pieces
    asked: list[str] = []

    def exact(oid: str) -> SceneObject:
        asked.append(oid)
        assert oid == "bowl"
        return first.with_pieces(bodies.pieces, bodies.outward_error)

    # piled: the ball dropped after the bowl, into the region the bowl stands in; a draw
    # whose bowl lands upside down on the ball rests on its hull's lid: not held, its pieces
    config = NESTING.model_copy(update={"hull_redraws": 0})  # the pieces at the first need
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


def nesting_seed(loads, exact) -> tuple[int, Composition]:
    """The first seed whose scene of ``loads`` takes the bowl's pieces at the first draw that
    needs them (``hull_redraws`` 0), and that scene."""
    config = NESTING.model_copy(update={"hull_redraws": 0})
    for seed in range(20):
        rng = np.random.default_rng(seed)
        composition = compose_scene(
            ["ball", "bowl"], loads.__getitem__, config, TABLE_Z, rng, exact=exact, bound=BOUND
        )
        if "pieces" in composition.bodies:
            return seed, composition
    raise AssertionError("no draw nested the ball in the bowl")


def test_a_draw_that_needs_pieces_places_the_same_objects_again_first(bowl, pieces):
    """With the default ``hull_redraws``, the draw that took the bowl's pieces at once is placed
    again (the same objects, the placement drawn anew), and the pieces are asked only where
    that many such placements in a row needed them."""
    first, ball, _, _ = ball_in(bowl)
    loads = {"bowl": first, "ball": ball}
    asked: list[str] = []

    def exact(oid: str) -> SceneObject:
        asked.append(oid)
        return first.with_pieces(pieces.pieces, pieces.outward_error)

    seed, at_once = nesting_seed(loads, exact)
    asked.clear()
    again = compose_scene(
        ["ball", "bowl"], loads.__getitem__, NESTING, TABLE_Z, np.random.default_rng(seed),
        exact=exact, bound=BOUND,
    )  # fmt: skip
    assert NESTING.hull_redraws >= 1
    assert again.redraws > at_once.redraws and again.requested == at_once.requested
    assert at_once.hull_redraws == 0 and 1 <= again.hull_redraws <= again.redraws
    if asked:  # hull_redraws placements in a row needed the pieces: then they are made
        assert again.redraws >= at_once.redraws + NESTING.hull_redraws
        assert again.hull_redraws == NESTING.hull_redraws
    else:
        assert "pieces" not in again.bodies


def test_the_last_draw_a_scene_may_make_takes_the_pieces_rather_than_fail(bowl, pieces):
    """The hull rule never places the last draw of ``max_redraws`` again: where that draw needs
    the pieces it takes them, the scene the pieces save is kept, and none fails for the rule."""
    first, ball, _, _ = ball_in(bowl)
    loads = {"bowl": first, "ball": ball}

    def exact(oid: str) -> SceneObject:
        return first.with_pieces(pieces.pieces, pieces.outward_error)

    seed, at_once = nesting_seed(loads, exact)
    config = NESTING.model_copy(update={"max_redraws": at_once.redraws})
    assert config.hull_redraws >= 1
    last = compose_scene(
        ["ball", "bowl"], loads.__getitem__, config, TABLE_Z, np.random.default_rng(seed),
        exact=exact, bound=BOUND,
    )  # fmt: skip
    assert last.hull_redraws == 0 and last.redraws == at_once.redraws
    assert last.bodies == at_once.bodies and "pieces" in last.bodies
    np.testing.assert_array_equal(last.T_world_object, at_once.T_world_object)


def test_a_cold_and_a_warm_collision_cache_give_the_same_scene(bowl, tmp_path):
    """Which draw a scene keeps never depends on what a collision cache held before: the bowl's
    pieces made now (cold) and read back (warm) settle the same scene, to the byte."""
    from gpnet_datagen.datagen.collision_pieces import cached_decomposer
    from gpnet_datagen.storage.collision_cache import CacheUse
    from gpnet_datagen.storage.store import open_store

    first, ball, _, _ = ball_in(bowl)
    loads = {"bowl": first, "ball": ball}
    cache = open_store(str(tmp_path / "collision-cache.zarr"))
    scenes, uses = [], []
    for _ in range(2):  # cold, then warm: a new decomposer each time, as a new run
        use = CacheUse()
        decomposer = cached_decomposer([cache], use)

        def exact(oid: str, decomposer=decomposer) -> SceneObject:
            bodies = decomposer(bowl, CollisionConfig(), oid)
            return first.with_pieces(bodies.pieces, bodies.outward_error)

        scenes.append(nesting_seed(loads, exact)[1])
        uses.append(use)
    assert (uses[0].misses, uses[0].hits) == (1, 0) and (uses[1].misses, uses[1].hits) == (0, 1)
    cold, warm = scenes
    assert cold.T_world_object.tobytes() == warm.T_world_object.tobytes()
    assert (cold.object_ids, cold.bodies, cold.redraws, cold.contact_errors) == (
        warm.object_ids,
        warm.bodies,
        warm.redraws,
        warm.contact_errors,
    )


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


def plank_scene(sunk: float):
    """A coarse plank (8 vertices, 0.5 m long) lying across a 0.3 m deep board, ``sunk`` m
    into it: every vertex overhangs the board's front or back, none lies inside it."""
    plank = trimesh.creation.box((0.02, 0.5, 0.02))
    board = np.array([[[-0.4, -0.15, 0.70], [0.4, 0.15, 0.72]]])  # a desk's 20 mm top
    T = np.eye(4)
    T[2, 3] = 0.72 + 0.01 - sunk
    scene = SceneRecord(
        scene_id="scene-000000",
        seed=0,
        mode="arranged",
        requested=1,
        redraws=0,
        removed=(),
        support="desk",
        support_z=0.72,
        support_boxes=board,
        region_center=(0.0, 0.0),
        region_size=(0.3, 0.3),
        step_deg=15.0,
        object_ids=("plank",),
        T_world_object=T[None],
        grasp_offsets=np.array([0, 0], np.int64),
        free=np.zeros((0, 24), bool),
        positive=np.zeros(0, bool),
    )
    return plank, scene, board


@pytest.mark.parametrize("sunk", [0.002, 0.0005])
def test_the_sink_check_takes_the_triangles_of_a_plank_across_a_board(sunk, tmp_path):
    import zarr

    from gpnet_datagen.storage.checks.validate import _check_placed, _GraspTables
    from gpnet_datagen.storage.layout import object_path

    plank, scene, board = plank_scene(sunk)
    vertices = plank.vertices @ scene.T_world_object[0, :3, :3].T + scene.T_world_object[0, :3, 3]
    inside = np.all((vertices > board[0, 0]) & (vertices < board[0, 1]), axis=1)
    assert not inside.any()  # the vertices alone never see it
    root = zarr.open_group(str(tmp_path / "store.zarr"), mode="w")
    group = root.create_group(object_path("plank"))
    for name, data in {
        "grasps/epsilon": np.zeros(0),
        "grasps/widths": np.zeros(0),
        "mesh/vertices": np.asarray(plank.vertices),
        "mesh/faces": np.asarray(plank.faces, np.int64),
    }.items():
        group.create_array(name, data=data)
    problems = _check_placed("scene-000000", scene, _GraspTables(root, {"plank"}), (2.0, 2.0))
    if sunk > 1e-3:
        assert [p.message for p in problems] == [
            "object plank reaches 2.0 mm into the support (more than 1 mm)"
        ]
    else:
        assert problems == []


def test_the_sink_check_finds_two_meshes_reaching_into_each_other():
    from gpnet_datagen.storage.checks.sink import placed_depths

    box = trimesh.creation.box((0.05, 0.05, 0.05))
    T = np.stack([np.eye(4), np.eye(4)])
    T[1, 0, 3] = 0.05 - 0.003  # 3 mm into its neighbour
    into_support, into_others = placed_depths(
        [(box.vertices, box.faces)] * 2, T, np.zeros((0, 2, 3))
    )
    assert into_support.tolist() == [0.0, 0.0]
    assert into_others[0, 1] == pytest.approx(0.003, abs=1e-6) and into_others[0, 0] == 0.0


def test_objects_known_to_have_no_exact_body_are_asked_first():
    """A draw that needs several objects' pieces asks first for those known to have none (a
    redraw at no cost), then those known to have them, then the rest, each by id."""
    from gpnet_datagen.workers.scenes.compose import _known_order

    known = {"cup": True, "bunny": False, "teddy": False}.get
    assert sorted(["plate", "cup", "teddy", "bunny", "bowl"], key=_known_order(known)) == [
        "bunny",
        "teddy",
        "cup",
        "bowl",
        "plate",
    ]


def test_only_what_lay_on_the_held_hulls_bridge_and_what_touches_it_moves():
    """Holding the bowl (0), the ball on its hull's lid (1) settles again, and the box (2)
    leaning on the ball with it; the cup (3), touching the bowl only where its hull is its
    surface, and the plate (4), touching nothing that moves, stay still as they rest."""
    from gpnet_datagen.workers.scenes.compose import _still
    from gpnet_datagen.workers.scenes.contact_certificate import Certificate
    from gpnet_datagen.workers.scenes.scene_settle import Contacts

    bridged = np.zeros((5, 5), bool)
    bridged[0, 1] = True
    certificate = Certificate(np.zeros(5), np.zeros(5), np.zeros(5), np.zeros(5, bool), bridged)
    pairs = np.array([[0, 1], [1, 2], [0, 3], [3, 4], [4, -1]])
    contacts = Contacts(pairs, np.zeros((5, 3)), np.zeros((5, 3)), np.zeros(5))
    held = np.array([True, False, False, False, False])
    assert _still(certificate, held, contacts, 5).tolist() == [False, False, False, True, True]


def test_a_held_bodys_reach_is_bullets_deepest_contact_with_a_body_that_is_not_held():
    """Between a held (static exact mesh) and a moving body the reach is the deepest of
    Bullet's contacts between the two, both ways; contacts with the support (-1) or between
    two moving bodies leave it alone."""
    from gpnet_datagen.workers.scenes.contact_certificate import body_penetration
    from gpnet_datagen.workers.scenes.scene_settle import Contacts

    box = centred(trimesh.creation.box((0.04, 0.04, 0.04)))
    objects = [SceneObject.of_mesh(f"box{k}", box, resting(box), np.ones(1)) for k in range(3)]
    T = np.repeat(np.eye(4)[None], 3, axis=0)
    T[:, 0, 3] = [0.0, 0.2, 0.4]  # far apart: fcl finds no reach between any two
    T[:, 2, 3] = TABLE_Z + 0.02
    boxes = np.array([[[-1.0, -1.0, TABLE_Z - 0.02], [1.0, 1.0, TABLE_Z]]])
    held = np.array([True, False, False])
    contacts = Contacts(
        pairs=np.array([[0, 1], [0, 1], [0, 2], [1, 2], [-1, 1]]),
        on_a=np.zeros((5, 3)),
        on_b=np.zeros((5, 3)),
        distance=np.array([-0.001, -0.003, 0.002, -0.05, -0.04]),
    )
    reach = body_penetration(objects, T, boxes, held, contacts)
    # 0-1: the deeper of 1 and 3 mm, on both; 0-2 apart (a positive distance is no reach); 1-2 both
    # move (fcl's, none here); the support's contact is the support check's
    assert reach == pytest.approx([0.003, 0.003, 0.0], abs=1e-9)


def test_a_scenes_hull_redraws_are_stored_only_where_some_and_counted_by_the_bench():
    """A scene record keeps ``hull_redraws`` where the hull rule placed a draw again (a record
    without them dumps as before it existed), and the bench's figures add them up beside the
    redraws in all."""
    from gpnet_datagen.datagen.bench.bench_scenes import SCENE_PHASES, figures
    from gpnet_datagen.schemas.config import RunConfig

    _, scene, _ = plank_scene(0.0)
    scene = scene.model_copy(update={"bodies": ("hull",), "contact_errors": (0.001,)})
    assert "hull_redraws" not in scene.model_dump()
    again = SceneRecord.model_validate(
        {**scene.model_dump(), "redraws": 3, "hull_redraws": 2, "scene_id": "scene-000001"}
    )
    assert again.model_dump()["hull_redraws"] == 2
    assert SceneRecord.model_validate(again.model_dump()).hull_redraws == 2
    t = dict.fromkeys(SCENE_PHASES, 1.0)
    out = figures(t, (1.0, 1.0), 2, [(0.1, scene), (0.2, again)], 0, 1, RunConfig())
    assert (out["redraws"], out["hull_redraws"]) == (3, 2)
