"""Hinge orientations, collision-free regions and their medians (SPEC §5)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from gpnet_datagen.schemas import GripperConfig
from gpnet_datagen.workers.grasps.gripper import gripper_boxes
from gpnet_datagen.workers.grasps.hinge import (
    free_regions,
    hinge_frames,
    object_collisions,
    reference_approach,
    table_collisions,
)

GRIPPER = GripperConfig()
STEP = GRIPPER.hinge_step_deg


def flags(*free_indices, h=24):
    free = np.zeros(h, dtype=bool)
    free[list(free_indices)] = True
    return free


def test_gripper_boxes_follow_the_spec_dimensions():
    left, right, palm = gripper_boxes(GRIPPER)
    np.testing.assert_allclose(right, [[0.04, -0.01, -0.04], [0.05, 0.01, 0.01]])
    np.testing.assert_allclose(left, [[-0.05, -0.01, -0.04], [-0.04, 0.01, 0.01]])
    np.testing.assert_allclose(palm, [[-0.05, -0.02, -0.07], [0.05, 0.02, -0.04]])
    swept = gripper_boxes(GRIPPER, GRIPPER.approach_distance)
    np.testing.assert_allclose(swept[:, 0, 2], [-0.14, -0.14, -0.17])


def test_frames_are_right_handed_and_turn_about_the_axis():
    axes = np.array([[1.0, 0, 0], [0, 0, 1.0], [0.6, 0, 0.8]])
    frames = hinge_frames(np.zeros((3, 3)), axes, 24)
    rotation = frames[..., :3, :3]
    np.testing.assert_allclose(np.linalg.det(rotation), 1.0)
    np.testing.assert_allclose(rotation[..., 0], np.broadcast_to(axes[:, None], (3, 24, 3)))
    # reference approach: towards object -z for a horizontal axis; a fixed tangent if vertical
    np.testing.assert_allclose(reference_approach(axes[:1]), [[0, 0, -1.0]])
    np.testing.assert_allclose(reference_approach(axes[1:2]), [[1.0, 0, 0]])
    # consecutive orientations differ by the step
    cos = np.sum(rotation[:, 1:, :, 2] * rotation[:, :-1, :, 2], axis=-1)
    np.testing.assert_allclose(cos, np.cos(np.radians(STEP)))


def test_region_medians_including_one_that_wraps_past_360():
    medians, counts, full = free_regions(flags(22, 23, 0, 1, 2), STEP)
    assert counts == 1 and not full
    assert medians[0] == pytest.approx(0.0)
    medians, counts, _ = free_regions(flags(23, 0), STEP)
    assert medians[0] == pytest.approx(352.5)  # between 345° and 0°
    medians, counts, _ = free_regions(flags(3, 4, 5, 10, 20, 21), STEP)
    assert counts == 3
    np.testing.assert_allclose(medians[:3], [60.0, 150.0, 307.5])
    assert np.isnan(medians[3:]).all()


def test_full_and_empty_circles():
    medians, counts, full = free_regions(np.ones(24, dtype=bool), STEP)
    assert full and counts == 1 and np.isnan(medians).all()
    medians, counts, full = free_regions(np.zeros(24, dtype=bool), STEP)
    assert not full and counts == 0 and np.isnan(medians).all()


def test_regions_are_vectorised_over_leading_axes():
    rng = np.random.default_rng(0)
    free = rng.uniform(size=(5, 7, 24)) < 0.5
    medians, counts, _ = free_regions(free, STEP)
    assert medians.shape == (5, 7, 12) and counts.shape == (5, 7)
    for index in np.ndindex(5, 7):
        one, count, _ = free_regions(free[index], STEP)
        assert count == counts[index]
        np.testing.assert_array_equal(one, medians[index])


def flat_box_grasp():
    """A 6 x 10 x 3 cm box lying on the table, grasped across x through its centre."""
    box = trimesh.creation.box((0.06, 0.10, 0.03))
    T_world_object = np.eye(4)
    T_world_object[2, 3] = 0.015
    centre = np.zeros((1, 3))
    axis = np.array([[1.0, 0.0, 0.0]])
    return box, T_world_object[None], hinge_frames(centre, axis, GRIPPER.num_hinge_steps)


def test_flat_box_on_the_table_is_free_around_top_down():
    box, poses, frames = flat_box_grasp()
    # object frame = world orientation here, so angle 0 (approach along object -z) is
    # top-down, and the free region wraps past 360°
    approach = frames[0, :, :3, 2]
    top_down = int(np.argmin(approach[:, 2]))
    assert top_down == 0
    blocked = object_collisions(box, frames, GRIPPER)[None] | table_collisions(
        frames, poses, GRIPPER, 0.0
    )
    free = ~blocked[0, 0]
    medians, counts, _ = free_regions(free, STEP)
    assert counts == 1 and free[top_down]
    assert medians[0] == pytest.approx(0.0)
    assert free[23] and free[1]  # symmetric about top-down
    assert not free[12]  # from below, through the table
    assert 3 <= free.sum() < 24


def test_gripper_against_object_matches_the_geometry():
    cube = trimesh.creation.box((0.06, 0.06, 0.06))
    axis = np.array([[1.0, 0.0, 0.0]])
    frames = hinge_frames(np.zeros((1, 3)), axis, 24)
    hits = object_collisions(cube, frames, GRIPPER)[0]
    # approaching square to a face the palm stays 4 cm out, clear of the 3 cm half-width;
    # at 45° the cube's 4.24 cm half-diagonal reaches the palm
    angles = np.arange(24) * STEP
    assert not hits[np.isin(angles % 90, [0])].any()
    assert hits[np.isin(angles % 90, [45])].all()
    # a cube wider than the opening: the open fingers hit it from every side
    wide = trimesh.creation.box((0.09, 0.06, 0.06))
    assert object_collisions(wide, frames, GRIPPER).all()
    # another gripper is a config change: a 0.12 m opening clears it again
    wider = GRIPPER.model_copy(update={"opening": 0.12})
    assert not object_collisions(wide, frames, wider)[0, 0]


def test_a_box_inside_the_object_is_a_collision():
    # a grasp centred deep inside a large block: the swept boxes lie wholly inside it
    block = trimesh.creation.box((1.0, 1.0, 1.0))
    frames = hinge_frames(np.zeros((1, 3)), np.array([[1.0, 0, 0]]), 24)
    assert object_collisions(block, frames, GRIPPER).all()
    # and an object wholly inside a finger's swept box
    pebble = trimesh.creation.box((0.002, 0.002, 0.002))
    pebble.apply_translation([0.045, 0.0, -0.05])
    assert object_collisions(pebble, frames, GRIPPER)[0, 12]


def test_grasp_touching_the_table_from_below_has_no_free_orientation():
    frames = hinge_frames(np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0]]), 24)
    T_world_object = np.eye(4)
    T_world_object[2, 3] = -0.002  # the grasp centre 2 mm under the table top
    assert table_collisions(frames, T_world_object[None], GRIPPER, 0.0).all()
    T_world_object[2, 3] = 0.5  # far above the table nothing is blocked
    assert not table_collisions(frames, T_world_object[None], GRIPPER, 0.0).any()


def random_grasps(n, rng, spread=0.05):
    centres = rng.uniform(-spread, spread, (n, 3))
    axes = rng.normal(size=(n, 3))
    return centres, axes / np.linalg.norm(axes, axis=-1, keepdims=True)


def swept_fcl_objects(frames):
    """python-fcl boxes of the swept gripper for every (grasp, orientation)."""
    import fcl

    boxes = gripper_boxes(GRIPPER, GRIPPER.approach_distance)
    out = np.empty(frames.shape[:2], dtype=object)
    for g, h in np.ndindex(out.shape):
        R, t = frames[g, h, :3, :3], frames[g, h, :3, 3]
        out[g, h] = [
            fcl.CollisionObject(fcl.Box(*(b[1] - b[0])), fcl.Transform(R, t + R @ b.mean(axis=0)))
            for b in boxes
        ]
    return out


def test_closed_form_table_check_agrees_with_fcl_against_a_table_box():
    import fcl

    rng = np.random.default_rng(4)
    frames = hinge_frames(*random_grasps(30, rng), GRIPPER.num_hinge_steps)
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, :3, :3] = trimesh.transformations.random_rotation_matrix(rng.uniform(size=3))[:3, :3]
    poses[1, :3, :3] = np.eye(3)
    poses[:, 2, 3] = [0.03, 0.08, 0.12]
    closed_form = table_collisions(frames, poses, GRIPPER, table_z=0.0)
    table = fcl.CollisionObject(fcl.Box(10.0, 10.0, 1.0), fcl.Transform(np.array([0, 0, -0.5])))
    for p, T in enumerate(poses):
        world = np.einsum("ij,ghjk->ghik", T, frames)
        for (g, h), boxes in np.ndenumerate(swept_fcl_objects(world)):
            hit = any(
                fcl.collide(b, table, fcl.CollisionRequest(), fcl.CollisionResult()) for b in boxes
            )
            assert hit == closed_form[p, g, h], (p, g, h)
    assert 0.05 < closed_form.mean() < 0.95  # both outcomes are exercised


def test_object_check_agrees_with_points_sampled_in_the_boxes():
    from conftest import catalogue_urdf
    from gpnet_datagen.schemas import MeshConfig
    from gpnet_datagen.workers.mesh.mesh_io import load_source
    from gpnet_datagen.workers.mesh.prepare import prepare_mesh

    mesh = prepare_mesh(
        load_source(catalogue_urdf(3), "003"), MeshConfig(), np.random.default_rng(0)
    ).mesh
    rng = np.random.default_rng(5)
    frames = hinge_frames(*random_grasps(20, rng, 0.09), GRIPPER.num_hinge_steps)
    hits = object_collisions(mesh, frames, GRIPPER)
    boxes = gripper_boxes(GRIPPER, GRIPPER.approach_distance)
    # points filling each swept box, in the grasp frame
    u = rng.uniform(size=(400, 3))
    local = np.concatenate([b[0] + u * (b[1] - b[0]) for b in boxes])
    world = np.einsum("ghij,nj->ghni", frames[..., :3, :3], local) + frames[..., None, :3, 3]
    inside = mesh.contains(world.reshape(-1, 3)).reshape(world.shape[:3]).any(axis=-1)
    assert np.all(hits[inside])  # a box holding object points collides
    assert inside.sum() >= 0.8 * hits.sum()  # and the sampled points find most collisions
    assert 0.05 < hits.mean() < 0.95


def test_hinge_turns_right_handed_about_the_grasp_axis():
    frames = hinge_frames(np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0]]), 24)
    s, c = np.sin(np.radians(STEP)), np.cos(np.radians(STEP))
    # R_x(15°) applied to the reference approach (0, 0, -1)
    np.testing.assert_allclose(frames[0, 1, :3, 2], [0.0, s, -c], atol=1e-12)


def test_object_just_outside_every_box_does_not_collide():
    # regression: a pebble at twice a box's offset from the grasp centre was taken as inside
    frames = hinge_frames(np.zeros((1, 3)), np.array([[1.0, 0, 0]]), 24)
    boxes = gripper_boxes(GRIPPER, GRIPPER.approach_distance)
    for box in boxes:
        pebble = trimesh.creation.box((0.002, 0.002, 0.002))
        local = 2.0 * box.mean(axis=0)
        pebble.apply_translation(frames[0, 0, :3, :3] @ local)
        assert not object_collisions(pebble, frames[:, :1], GRIPPER).any()


def test_clearance_frees_only_orientations_that_keep_their_distance():
    """A 6 cm cube grasped square to a face: palm and fingers stay 1 cm clear of it. With a
    9 mm clearance that orientation stays free, with 11 mm it is blocked; the table too."""
    cube = trimesh.creation.box((0.06, 0.06, 0.06))
    frames = hinge_frames(np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0]]), 24)
    square = np.isin(np.arange(24) * STEP % 90, [0])
    assert not object_collisions(cube, frames, GRIPPER)[0, square].any()
    near = GRIPPER.model_copy(update={"clearance": 0.009})
    far = GRIPPER.model_copy(update={"clearance": 0.011})
    assert not object_collisions(cube, frames, near)[0, square].any()
    assert object_collisions(cube, frames, far)[0, square].all()
    # the table: the cube resting on it, grasped 3 cm up, approached from the side (90°):
    # the palm's 4 cm then stands upright, its lower face 1 cm above the table
    poses = np.eye(4)[None].copy()
    poses[0, 2, 3] = 0.03
    side = frames[:, 6:7]  # 90° from the reference (the approach along object -z)
    assert not table_collisions(side, poses, GripperConfig(clearance=0.009), 0.0).any()
    assert table_collisions(side, poses, GripperConfig(clearance=0.011), 0.0).all()
    # the audit's physical gripper is never grown
    assert np.array_equal(gripper_boxes(far), gripper_boxes(GRIPPER))


def test_the_first_colliding_box_settles_an_orientation():
    """The boxes of an orientation are tested until one meets the object, and containment
    only where none did: the result must be that of testing every box, fcl against the mesh
    and each box centre for containment, on a concave mesh (pybullet_data's duck). ``where``
    tests only the orientations it names and leaves the others False."""
    from pathlib import Path

    import fcl
    import pybullet_data

    duck = trimesh.load(Path(pybullet_data.getDataPath()) / "duck.obj", force="mesh")
    duck.apply_scale(0.08 / max(duck.extents)).apply_translation(-duck.centroid)
    rng = np.random.default_rng(5)
    centres = rng.uniform(-0.02, 0.02, (6, 3))
    axes = rng.normal(size=(6, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    frames = hinge_frames(centres, axes, GRIPPER.num_hinge_steps)
    boxes = gripper_boxes(GRIPPER, GRIPPER.approach_distance, GRIPPER.clearance)
    bvh = fcl.BVHModel()
    bvh.beginModel(len(duck.vertices), len(duck.faces))
    bvh.addSubModel(duck.vertices, duck.faces)
    bvh.endModel()
    target = fcl.CollisionObject(bvh, fcl.Transform())
    every = np.zeros(frames.shape[:2] + (len(boxes),), bool)
    for g, h, b in np.ndindex(every.shape):  # the reference: every box, no shortcut
        R, t = frames[g, h, :3, :3], frames[g, h, :3, 3]
        centre = t + R @ boxes[b].mean(axis=0)
        probe = fcl.CollisionObject(fcl.Box(*(boxes[b, 1] - boxes[b, 0])), fcl.Transform(R, centre))
        met = fcl.collide(probe, target, fcl.CollisionRequest(), fcl.CollisionResult()) > 0
        every[g, h, b] = met or bool(duck.contains(centre[None])[0])
    expected = every.any(axis=-1)
    assert expected.any() and not expected.all()  # both outcomes occur
    assert np.array_equal(object_collisions(duck, frames, GRIPPER), expected)
    where = rng.random(expected.shape) < 0.5
    assert np.array_equal(object_collisions(duck, frames, GRIPPER, where=where), expected & where)
    with pytest.raises(ValueError, match="where: shape"):
        object_collisions(duck, frames, GRIPPER, where=where[:2])


def test_cross_gives_the_bits_of_numpy_cross():
    from gpnet_datagen.workers.frames import cross

    rng = np.random.default_rng(2)
    a, b = rng.normal(size=(50, 4, 3)), rng.normal(size=(50, 4, 3))
    assert np.array_equal(cross(a, b), np.cross(a, b))
    assert np.array_equal(cross(a[0, 0], b[0, 0]), np.cross(a[0, 0], b[0, 0]))
