"""Scenes composed from annotated objects and settled in pybullet (SPEC §9)."""

from __future__ import annotations

import fcl
import numpy as np
import pytest
import trimesh

from conftest import catalogue_urdf
from gpnet_datagen.schemas.config import AnnotationConfig, SceneConfig
from gpnet_datagen.schemas.errors import SceneError
from gpnet_datagen.workers import annotate_object
from gpnet_datagen.workers.scenes.compose import compose_scene
from gpnet_datagen.workers.scenes.contacts import penetration_depths
from gpnet_datagen.workers.scenes.placement import draw_count, draw_mode, place_arranged
from gpnet_datagen.workers.scenes.scene_objects import SceneObject
from gpnet_datagen.workers.scenes.scene_settle import settle_scene

TABLE_Z = -0.005


def box(object_id: str, extents: tuple[float, float, float]) -> SceneObject:
    """A box centred on its centre of mass, one stable pose: resting with z along extents[2]."""
    T = np.eye(4)
    T[2, 3] = TABLE_Z + extents[2] / 2.0
    vertices = trimesh.creation.box(extents=extents).vertices
    return SceneObject(object_id, [vertices], T[None], np.array([1.0]), float(np.prod(extents)))


BOXES = {"cube": box("cube", (0.05, 0.05, 0.05)), "brick": box("brick", (0.04, 0.06, 0.08))}


@pytest.fixture(scope="module")
def objects() -> dict[str, SceneObject]:
    """The two boxes and catalogue object 000 (five convex pieces, 0.26 × 0.35 × 0.09 m)."""
    config = AnnotationConfig.model_validate(
        {
            "sampling": {"target_grasps": 20},
            "stable_poses": {"max_poses": 2},
            "table": {"top_z": TABLE_Z},
        }
    )
    record = annotate_object(catalogue_urdf(0), config, seed=0, object_id="mesh")
    mesh = SceneObject(
        "mesh",
        record.collision.pieces(),
        record.stable_poses.transforms,
        record.stable_poses.probabilities,
        record.volume,
    )
    return {**BOXES, "mesh": mesh}


def scene(**fields) -> SceneConfig:
    return SceneConfig.model_validate(fields)


def check_standing(composition, objects, config: SceneConfig) -> None:
    """Every centre of mass on the table (2 x 2 m about the origin) above its top, no overlap
    beyond 1 mm."""
    T = composition.T_world_object
    assert T.shape == (len(composition.object_ids), 4, 4)
    assert np.all(np.abs(T[:, :2, 3]) <= 1.0)
    assert np.all(T[:, 2, 3] > TABLE_Z)
    placed = [objects[i] for i in composition.object_ids]
    assert penetration_depths(placed, T).max(initial=0.0) <= 0.001


def test_penetration_depths_of_two_cubes_is_their_overlap():
    cube = BOXES["cube"]
    T = np.repeat(np.eye(4)[None], 3, axis=0)
    T[1, 0, 3] = 0.047  # overlaps the first by 3 mm
    T[2, 0, 3] = 0.2  # apart from both
    depth = penetration_depths([cube, cube, cube], T)
    assert depth.shape == (3, 3)
    np.testing.assert_allclose(depth, depth.T)
    assert depth[0, 1] == pytest.approx(0.003, abs=1e-6)
    assert np.all(np.diag(depth) == 0) and depth[0, 2] == 0 and depth[1, 2] == 0


def test_draws_follow_the_config():
    rng = np.random.default_rng(0)
    assert {draw_mode(scene(mode="mixed"), rng) for _ in range(50)} == {"arranged", "piled"}
    assert draw_mode(scene(mode="piled"), rng) == "piled"
    arranged = [draw_count("arranged", scene(arranged_objects=(2, 4)), rng) for _ in range(200)]
    assert set(arranged) == {2, 3, 4}
    piled = [draw_count("piled", scene(piled_mean=4.0, piled_max=5), rng) for _ in range(200)]
    assert min(piled) >= 1 and max(piled) == 5


@pytest.mark.parametrize("name", ["cube", "mesh"])
def test_an_object_left_in_a_stable_pose_barely_moves(objects, name):
    """The pybullet base frame is the object frame: origin at the centre of mass."""
    obj = objects[name]
    T0 = obj.stable_poses[:1].copy()
    T, kept, removed, steps = settle_scene([obj], T0, scene(region_size=(1.0, 1.0)), TABLE_Z)
    assert kept == [0] and removed == [] and steps < 100
    assert np.linalg.norm(T[0, :3, 3] - T0[0, :3, 3]) < 0.001
    assert np.abs(T[0, :3, :3] - T0[0, :3, :3]).max() < 0.01


def test_arranged_placements_keep_the_clearance():
    config = scene(clearance=0.01, region_size=(0.3, 0.3))
    cubes = [BOXES["cube"], BOXES["brick"]] * 4
    T, placed = place_arranged(cubes, config, TABLE_Z, np.random.default_rng(1))
    assert len(placed) == len(T) >= 4
    bodies = []
    for k, Tk in zip(placed, T, strict=True):
        obj = cubes[k]
        hull = trimesh.convex.convex_hull(obj.pieces[0])
        model = fcl.BVHModel()
        model.beginModel(len(hull.vertices), len(hull.faces))
        model.addSubModel(hull.vertices, hull.faces)
        model.endModel()
        bodies.append(fcl.CollisionObject(model, fcl.Transform(Tk[:3, :3], Tk[:3, 3])))
        # a stable pose turned about world z, lifted, its origin on the eroded region
        np.testing.assert_allclose(Tk[:3, 2], obj.stable_poses[0][:3, 2], atol=1e-12)
        assert Tk[2, 3] == pytest.approx(obj.stable_poses[0][2, 3] + config.lift)
        assert np.all(np.abs(Tk[:2, 3]) <= 0.15 - config.erosion)
    for a in range(len(bodies)):
        for b in range(a):
            gap = fcl.distance(bodies[a], bodies[b], fcl.DistanceRequest(), fcl.DistanceResult())
            assert gap >= config.clearance - 1e-9


def test_arranged_placement_gives_up_after_its_tries():
    config = scene(region_size=(0.03, 0.03), erosion=0.0, max_object_tries=3, max_tries=5)
    T, placed = place_arranged([BOXES["cube"]] * 4, config, TABLE_Z, np.random.default_rng(0))
    assert placed == [0] and T.shape == (1, 4, 4)


@pytest.mark.parametrize("seed", [0, 1])
def test_arranged_scene_stands_apart_on_the_region(objects, seed):
    config = scene(mode="arranged", arranged_objects=(3, 5), region_size=(0.5, 0.5))
    rng = np.random.default_rng(seed)
    composition = compose_scene(
        ["cube", "brick", "mesh"], objects.__getitem__, config, TABLE_Z, rng
    )
    assert composition.mode == "arranged"
    assert 3 <= composition.requested <= 5
    assert len(composition.object_ids) + len(composition.removed) == composition.requested
    assert all(reason == "no_placement" for _, reason in composition.removed)
    check_standing(composition, objects, config)


def test_piled_cubes_stand_after_the_walls_go():
    config = scene(mode="piled", piled_mean=6.0, piled_max=6, region_size=(0.15, 0.15))
    composition = compose_scene(
        ["cube", "brick"], BOXES.__getitem__, config, TABLE_Z, np.random.default_rng(2)
    )
    assert composition.mode == "piled" and composition.requested == 6
    assert len(composition.object_ids) + len(composition.removed) == composition.requested
    assert len(composition.object_ids) >= config.min_objects("piled")
    # settled after each of the drops, then once more without walls
    assert composition.settle_steps > composition.requested
    check_standing(composition, BOXES, config)
    # stacked: a small region holds six boxes only if some rest on others
    assert composition.T_world_object[:, 2, 3].max() > TABLE_Z + 0.05


def test_objects_off_the_support_are_removed_and_recorded():
    """SPEC §9: an object whose centre of mass left the support's footprint is removed; one
    beside the region, still on the table, stays."""
    cube = BOXES["cube"]
    config = scene(region_center=(0.95, 0.0), region_size=(0.3, 0.3))
    T = np.repeat(cube.stable_poses, 4, axis=0)
    # on the region; on the table beside it; centre past the table's edge; off the table
    T[:, 0, 3] = [0.9, 0.6, 1.02, 1.2]
    T[:, 2, 3] += 0.001
    others = [box("beside", (0.05,) * 3), box("tips", (0.05,) * 3), box("falls", (0.05,) * 3)]
    settled, kept, removed, _ = settle_scene([cube, *others], T, config, TABLE_Z)
    assert kept == [0, 1]
    assert removed == [("tips", "left_support"), ("falls", "left_support")]
    np.testing.assert_allclose(settled[:, 0, 3], [0.9, 0.6], atol=1e-3)


def test_same_seed_gives_the_same_scene(objects):
    config = scene(mode="mixed", region_size=(0.5, 0.5), piled_max=4)
    ids = ["cube", "brick", "mesh"]
    for seed, mode in ((1, "arranged"), (4, "piled")):
        first, again = (
            compose_scene(ids, objects.__getitem__, config, TABLE_Z, np.random.default_rng(seed))
            for _ in range(2)
        )
        assert first.object_ids == again.object_ids and first.removed == again.removed
        assert np.array_equal(first.T_world_object, again.T_world_object)
        assert (first.mode, first.settle_steps) == (again.mode, again.settle_steps)
        assert first.mode == mode


def test_a_scene_that_cannot_hold_two_objects_fails_after_its_redraws():
    config = scene(arranged_objects=(2, 3), region_size=(0.03, 0.03), erosion=0.0, max_redraws=2)
    with pytest.raises(SceneError) as caught:
        compose_scene(["cube"], BOXES.__getitem__, config, TABLE_Z, np.random.default_rng(0))
    assert caught.value.reason == "too_few_objects"


def test_a_piled_scene_needs_two_objects_even_where_arranged_ones_hold_one():
    """SPEC §9: fewer than 2 objects is redrawn, 1 only for arranged with a single-object
    config: a piled draw of that config that keeps one object is redrawn, then refused."""
    single = scene(arranged_objects=(1, 1), piled_max=1, max_redraws=1)
    assert single.min_objects("arranged") == 1 and single.min_objects("piled") == 2
    arranged = compose_scene(["cube"], BOXES.__getitem__, single, TABLE_Z, np.random.default_rng(0))
    assert arranged.object_ids == ("cube",)
    piled = single.model_copy(update={"mode": "piled"})
    with pytest.raises(SceneError) as refused:
        compose_scene(["cube"], BOXES.__getitem__, piled, TABLE_Z, np.random.default_rng(0))
    assert refused.value.reason == "too_few_objects"


def test_the_clearance_test_asks_only_near_pieces_and_agrees_with_every_pair(objects, monkeypatch):
    """``clear_of`` skips the pairs of pieces whose bounding spheres are at least the
    clearance apart: its verdict is python-fcl's over every pair of pieces, near the
    clearance too (a many-pieced object against another, moved about)."""
    from gpnet_datagen.workers.scenes.contacts import clear_of, fcl_pieces, placed

    mesh, brick = objects["mesh"], BOXES["brick"]
    assert len(mesh.pieces) > 1
    rng = np.random.default_rng(3)
    request, verdicts, asked, distance = fcl.DistanceRequest(), [], [], fcl.distance
    fixed = placed(mesh, fcl_pieces(mesh), np.eye(4))
    moving = fcl_pieces(brick)
    for _ in range(150):
        T = np.eye(4)
        T[:3, :3] = trimesh.transformations.random_rotation_matrix(rng.random(3))[:3, :3]
        T[:3, 3] = rng.uniform(-0.25, 0.25, 3)
        mover = placed(brick, moving, T)
        every = min(
            fcl.distance(a, b, request, fcl.DistanceResult())
            for a in mover.shapes
            for b in fixed.shapes
        )
        clearance = float(rng.choice([0.002, max(every, 0.0) + 1e-4, max(every - 1e-4, 0.0)]))
        with monkeypatch.context() as patch:  # python-fcl's own distance, counted
            patch.setattr(fcl, "distance", lambda *a: asked.append(1) or distance(*a))
            verdict = clear_of(mover, [fixed], clearance)
        assert verdict == (every >= clearance), (every, clearance)
        verdicts.append(verdict)
    assert any(verdicts) and not all(verdicts)
    pairs = 150 * len(brick.pieces) * len(mesh.pieces)
    assert len(asked) < pairs / 2, (len(asked), pairs)  # the far pairs are never asked
