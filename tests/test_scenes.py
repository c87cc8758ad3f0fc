"""Scenes in closed form (SPEC §9): grasp flags against the other objects and the support,
occlusion between objects, instance maps from the hit geometry."""

from __future__ import annotations

import fcl
import numpy as np
import pytest
import trimesh

from gpnet_datagen.render.cameras import Camera, look_at_pose, project
from gpnet_datagen.render.depth import RayCastRenderer
from gpnet_datagen.render.labels import scene_labels, views_labels
from gpnet_datagen.render.views import placed_grasps, scene_mesh
from gpnet_datagen.render.world import RenderWorld
from gpnet_datagen.schemas.config import AnnotationConfig, GripperConfig, RenderConfig
from gpnet_datagen.schemas.scenes import SceneRecord, pack_free, unpack_free
from gpnet_datagen.schemas.views import LabelRows
from gpnet_datagen.workers import annotate_object
from gpnet_datagen.workers.grasps.gripper import box_corners, gripper_boxes
from gpnet_datagen.workers.grasps.hinge import hinge_frames
from gpnet_datagen.workers.scenes.scene_grasps import scene_free

GRIPPER = GripperConfig()
RENDER = RenderConfig()
# cubes of 5-5.5 cm: narrower than the gripper's 8 cm opening, so that many grasps are free
CONFIG = AnnotationConfig.model_validate(
    {"stable_poses": {"max_poses": 1}, "mesh": {"width_min": 0.05, "width_max": 0.055}}
)


@pytest.fixture(scope="module")
def cube():
    return annotate_object(trimesh.creation.box((0.06, 0.06, 0.06)), CONFIG, seed=0)


def placed(record, x: float, y: float = 0.0) -> np.ndarray:
    """T_world_object of ``record``'s first stable pose moved to (x, y)."""
    T = record.stable_poses.transforms[0].copy()
    T[:2, 3] = (x, y)
    return T


def side(record) -> float:
    return float(np.ptp(record.vertices, axis=0).max())


def swept_world(record, T_world_object: np.ndarray) -> np.ndarray:
    """Per (grasp, orientation, box) the swept gripper box's (rotation, centre, extents)."""
    frames = T_world_object @ hinge_frames(
        record.grasps.centres, record.grasps.axes, GRIPPER.num_hinge_steps
    )
    boxes = gripper_boxes(GRIPPER, GRIPPER.approach_distance, GRIPPER.clearance)
    centres = frames[..., None, :3, 3] + np.einsum(
        "ghij,bj->ghbi", frames[..., :3, :3], boxes.mean(axis=1)
    )
    return frames, centres, boxes[:, 1] - boxes[:, 0]


def test_grasps_blocked_by_a_neighbour_are_free_once_it_moves_away(cube):
    s = side(cube)
    T_a = placed(cube, 0.0)
    near, far = placed(cube, s + 0.01), placed(cube, 1.0)
    free_near = scene_free([cube, cube], np.stack([T_a, near]), GRIPPER, 0.0)[0]
    free_far = scene_free([cube, cube], np.stack([T_a, far]), GRIPPER, 0.0)[0]
    # alone on the table, the scene's flags are the stable pose's own
    np.testing.assert_array_equal(free_far, cube.hinge.free[0])
    assert not np.any(free_near & ~free_far)
    lost = free_far & ~free_near
    assert lost.sum() > 0.05 * free_far.sum()
    # independently, with python-fcl boxes: every orientation lost reaches the neighbour's
    # box, every orientation kept stays clear of it
    frames, centres, extents = swept_world(cube, T_a)
    neighbour = fcl.CollisionObject(fcl.Box(s, s, s), fcl.Transform(near[:3, :3], near[:3, 3]))
    probes = [fcl.CollisionObject(fcl.Box(*e)) for e in extents]
    for g, h in zip(*np.nonzero(free_far), strict=True):
        hit = False
        for b, probe in enumerate(probes):
            probe.setTransform(fcl.Transform(frames[g, h, :3, :3], centres[g, h, b]))
            hit |= fcl.collide(probe, neighbour, fcl.CollisionRequest(), fcl.CollisionResult()) > 0
        assert hit == bool(lost[g, h]), (g, h)


def test_no_free_orientation_reaches_below_the_support(cube):
    s = side(cube)
    poses = np.stack([placed(cube, 0.0), placed(cube, s + 0.01)])
    free = scene_free([cube, cube], poses, GRIPPER, 0.0)
    corners = box_corners(gripper_boxes(GRIPPER, GRIPPER.approach_distance)).reshape(-1, 3)
    for k in range(2):
        frames = poses[k] @ hinge_frames(
            cube.grasps.centres, cube.grasps.axes, GRIPPER.num_hinge_steps
        )
        lowest = (frames[..., 2, :3] @ corners.T).min(axis=-1) + frames[..., 2, 3]
        assert free[k].any() and np.all(lowest[free[k]] >= -1e-9)
        # an approach that starts below the top, from underneath, is never free
        start = frames[..., 2, 3] - GRIPPER.approach_distance * frames[..., 2, 2]
        assert not np.any(free[k] & (start < 0.0))


def test_free_masks_pack_into_24_bits():
    rng = np.random.default_rng(0)
    free = rng.random((50, 24)) < 0.5
    packed = pack_free(free)
    assert packed.shape == (50, 3) and packed.dtype == np.uint8
    np.testing.assert_array_equal(unpack_free(packed, 24), free)
    bits = packed[:, 0].astype(int) | packed[:, 1].astype(int) << 8 | packed[:, 2].astype(int) << 16
    np.testing.assert_array_equal(bits, (free * (1 << np.arange(24))).sum(axis=1))


def scene_of(records, poses) -> SceneRecord:
    free = scene_free(records, poses, GRIPPER, 0.0)
    positive = [f.any(-1) & (r.grasps.epsilon >= 0.5) for f, r in zip(free, records, strict=True)]
    return SceneRecord(
        scene_id="scene-test",
        seed=0,
        mode="arranged",
        requested=len(records),
        redraws=0,
        removed=(),
        support_z=0.0,
        region_center=(0.0, 0.0),
        region_size=(0.3, 0.3),
        step_deg=GRIPPER.hinge_step_deg,
        object_ids=tuple(f"o{k}" for k in range(len(records))),
        T_world_object=poses,
        grasp_offsets=np.concatenate([[0], np.cumsum([len(f) for f in free])]).astype(np.int64),
        free=np.concatenate(free),
        positive=np.concatenate(positive),
    )


def camera(position, target, azimuth=0.0) -> Camera:
    k = np.array([[530.0, 0.0, 320.0], [0.0, 530.0, 240.0], [0.0, 0.0, 1.0]])
    pose = look_at_pose(np.asarray(position, float), np.asarray(target, float), azimuth)
    return Camera(k, pose, 640, 480)


def test_a_box_in_front_hides_the_contacts_behind_it(cube):
    blocker = annotate_object(trimesh.creation.box((0.06, 0.06, 0.06)), CONFIG, seed=1)
    s, b = side(cube), side(blocker)
    tall = np.eye(4)
    tall[:3, 3] = (0.12, 0.035, b / 2)  # between the camera and the +y half of the cube
    poses = np.stack([placed(cube, 0.0), tall])
    scene = scene_of([cube, blocker], poses)
    mesh, faces = scene_mesh([cube, blocker], poses)
    cam = camera((0.6, 0.0, 0.12), (0.0, 0.0, s / 2), azimuth=np.pi)
    depth, instance = RayCastRenderer().render_instances(
        RenderWorld(mesh, np.eye(4), 0.0, RENDER.table_size, faces), cam
    )
    rows, _ = scene_labels(placed_grasps(scene, [cube, blocker]), cam, depth, instance, RENDER)
    # independently, in closed form: the ray from the camera centre to each contact of the
    # cube against the blocker's box (slabs); a convex cube shows the contacts facing the camera
    contacts = cube.grasps.contacts @ poses[0][:3, :3].T + poses[0][:3, 3]  # (G, 2, 3) world
    origin = cam.T_world_camera[:3, 3]
    low, high = (
        blocker.vertices.min(axis=0) + tall[:3, 3],
        blocker.vertices.max(axis=0) + tall[:3, 3],
    )
    towards = contacts - origin
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (low - origin) / towards, (high - origin) / towards
    enter = np.minimum(t0, t1).max(axis=-1)
    leave = np.maximum(t0, t1).min(axis=-1)
    hidden = (enter < leave) & (enter < 1.0 - 1e-3) & (leave > 0)
    normals = cube.grasps.normals @ poses[0][:3, :3].T
    facing = np.sum(normals * -towards, axis=-1) / np.linalg.norm(towards, axis=-1) > 0.5
    seen = facing & ~hidden
    assert hidden.any() and seen.any()
    mine = rows.object_index == 1
    assert mine.any() and (rows.object_index == 2).any()
    camera_contacts = contacts @ cam.T_camera_world[:3, :3].T + cam.T_camera_world[:3, 3]
    pixels = np.round(project(camera_contacts.reshape(-1, 3), cam.intrinsics)).reshape(-1, 2, 2)
    for uv, g in zip(rows.uv[mine], rows.grasp_id[mine], strict=True):
        anchors = np.flatnonzero(np.all(pixels[g] == uv, axis=-1))
        assert len(anchors) and not hidden[g, anchors].all()  # the row's contact is not hidden
    # the pixels of the contacts the cast sees carry a row of the cube (one grasp a pixel)
    labelled = {tuple(uv) for uv in rows.uv[mine]}
    targets = {tuple(pixels[g, c]) for g, c in zip(*np.nonzero(seen), strict=True)}
    on_image = [t for t in targets if 0 <= t[0] < 640 and 0 <= t[1] < 480]
    assert len(labelled & set(on_image)) >= 0.9 * len(on_image)


def test_a_batch_of_views_is_each_view_labelled_alone_byte_for_byte(cube):
    """``views_labels`` projects a batch's contacts together: each view's rows and count of
    dropped contacts are the bytes of that view labelled alone, for a scene of two objects
    seen from cameras of their own intrinsics, one twice in the batch (its pixels are the
    other's: one row a pixel holds within a view, not across views) and one that sees
    nothing of them."""
    blocker = annotate_object(trimesh.creation.box((0.06, 0.06, 0.06)), CONFIG, seed=1)
    s, b = side(cube), side(blocker)
    tall = np.eye(4)
    tall[:3, 3] = (0.12, 0.035, b / 2)
    poses = np.stack([placed(cube, 0.0), tall])
    scene = scene_of([cube, blocker], poses)
    mesh, faces = scene_mesh([cube, blocker], poses)
    world = RenderWorld(mesh, np.eye(4), 0.0, RENDER.table_size, faces)
    front = camera((0.6, 0.0, 0.12), (0.0, 0.0, s / 2), azimuth=np.pi)
    above = camera((0.05, 0.02, 0.5), (0.05, 0.0, 0.0))
    wide = Camera(
        np.array([[410.0, 0.0, 300.0], [0.0, 430.0, 250.0], [0.0, 0.0, 1.0]]),
        look_at_pose(np.array([-0.3, -0.4, 0.35]), np.array([0.05, 0.0, 0.02]), 0.4),
        640,
        480,
    )
    away = camera((0.5, 0.0, 0.2), (1.5, 0.0, 0.2))
    cameras = [front, above, wide, front, away]
    images = RayCastRenderer().render_views(world, cameras)
    objects = placed_grasps(scene, [cube, blocker])
    batch = views_labels(objects, cameras, [d for d, _ in images], [i for _, i in images], RENDER)
    for cam, (depth, instance), (rows, dropped) in zip(cameras, images, batch, strict=True):
        alone, alone_dropped = scene_labels(objects, cam, depth, instance, RENDER)
        assert dropped == alone_dropped
        for name in LabelRows.model_fields:
            mine, theirs = getattr(rows, name), getattr(alone, name)
            assert mine.dtype == theirs.dtype and mine.tobytes() == theirs.tobytes(), name
        # and each row what SPEC §7/§7a ask of it, from the camera's own projection: its
        # grasp's anchor contact lands on its pixel at its depth, the pixel shows its object
        # at that depth within the tolerance, one row a pixel, rows in (v, u) order
        by_index = {o.index: o for o in objects}
        for r in range(len(rows)):
            o = by_index[int(rows.object_index[r])]
            T = cam.T_camera_world @ o.T_world_object
            contacts = o.grasps.contacts[rows.grasp_id[r]] @ T[:3, :3].T + T[:3, 3]  # (2, 3)
            hits = np.round(project(contacts, cam.intrinsics)) == rows.uv[r]
            anchor = np.flatnonzero(hits.all(axis=1))
            assert len(anchor) and np.isclose(contacts[anchor, 2], rows.contact_depth[r]).any()
            u, v = rows.uv[r]
            assert instance[v, u] == o.index
            assert abs(depth[v, u] - rows.contact_depth[r]) <= RENDER.visibility_tolerance + 1e-6
        key = rows.uv[:, 1].astype(np.int64) * cam.width + rows.uv[:, 0]
        assert np.all(np.diff(key) > 0)
    counts = [len(rows) for rows, _ in batch]
    assert min(counts[:4]) > 20 and counts[0] == counts[3] and counts[4] == 0
    assert {1, 2} <= set(batch[2][0].object_index.tolist())  # both objects in one view


def test_instances_come_from_the_geometry_at_a_depth_tie(cube):
    s = side(cube)
    poses = np.stack([placed(cube, 0.0), placed(cube, s)])  # face to face, tops level
    mesh, faces = scene_mesh([cube, cube], poses)
    cam = camera((s / 2, 0.0, 0.5), (s / 2, 0.0, 0.0))
    depth, instance = RayCastRenderer().render_instances(
        RenderWorld(mesh, np.eye(4), 0.0, RENDER.table_size, faces), cam
    )
    # where each pixel's ray meets the tops' plane z = s, in closed form
    v, u = np.mgrid[0:480, 0:640]
    rays = np.stack([(u - 320.0) / 530.0, (v - 240.0) / 530.0, np.ones_like(u, float)], -1)
    world = rays @ cam.T_world_camera[:3, :3].T
    t = (s - cam.T_world_camera[2, 3]) / world[..., 2]
    x = cam.T_world_camera[0, 3] + t * world[..., 0]
    y = cam.T_world_camera[1, 3] + t * world[..., 1]
    pixel = 0.5 / 530.0 * 0.5 * 2  # a pixel's footprint at this height, about 1 mm
    inner = np.abs(y) < s / 2 - 2 * pixel
    left = inner & (x > -s / 2 + 2 * pixel) & (x < s / 2 - 2 * pixel)
    right = inner & (x > s / 2 + 2 * pixel) & (x < 1.5 * s - 2 * pixel)
    assert left.sum() > 1000 and right.sum() > 1000
    assert np.all(instance[left] == 1) and np.all(instance[right] == 2)
    np.testing.assert_allclose(depth[left | right], 0.5 - s, atol=1e-5)


def test_a_lift_in_a_scene_meets_the_other_objects_in_place(cube):
    from gpnet_datagen.schemas.audit import AuditConfig
    from gpnet_datagen.schemas.config import TableConfig
    from gpnet_datagen.workers.physics.lift import LiftSimulator

    s = side(cube)
    T_object = placed(cube, 0.0)
    down = np.eye(4)  # closing along world x, approaching straight down onto the cube's centre
    down[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    down[:3, 3] = T_object[:3, 3]
    # a neighbour where the +x finger comes down (the finger spans x = 4 to 5 cm)
    neighbour = placed(cube, 0.045 + s / 2 - 0.002)
    with LiftSimulator(
        cube.collision.pieces(), GRIPPER, TableConfig(), AuditConfig(friction=0.8)
    ) as simulator:
        alone = simulator.run(T_object, down)
        crowded = simulator.run(T_object, down, neighbours=[(cube.collision.pieces(), neighbour)])
    assert alone.outcome == "lifted" and not alone.approach_contact
    assert crowded.outcome == "pregrasp_contact" or crowded.approach_contact


def test_a_swept_box_that_misses_every_bounding_box_is_never_tested():
    """The scene's shortcut: a swept gripper box found apart from every other object's
    bounding box must be apart indeed (python-fcl, box against box); boxes that meet are
    found, so that python-fcl decides them."""
    from scipy.spatial.transform import Rotation

    from gpnet_datagen.workers.scenes.scene_grasps import _meets_bounds

    rng = np.random.default_rng(2)
    boxes = gripper_boxes(GRIPPER, GRIPPER.approach_distance, GRIPPER.clearance)
    bounds = np.array(
        [[[0.05, -0.03, 0.0], [0.11, 0.03, 0.06]], [[-0.2, 0.1, 0.0], [-0.1, 0.2, 0.1]]]
    )
    frames = np.tile(np.eye(4), (400, 1, 1))
    frames[:, :3, :3] = Rotation.random(400, random_state=3).as_matrix()
    frames[:, :3, 3] = rng.uniform(-0.2, 0.2, (400, 3))
    met = _meets_bounds(frames, boxes, bounds)
    aabbs = [
        fcl.CollisionObject(fcl.Box(*(hi - lo)), fcl.Transform(np.eye(3), (lo + hi) / 2))
        for lo, hi in bounds
    ]
    for n, frame in enumerate(frames):
        hit = False
        for lo, hi in boxes:
            centre = frame[:3, 3] + frame[:3, :3] @ ((lo + hi) / 2)
            probe = fcl.CollisionObject(fcl.Box(*(hi - lo)), fcl.Transform(frame[:3, :3], centre))
            for aabb in aabbs:
                hit |= fcl.collide(probe, aabb, fcl.CollisionRequest(), fcl.CollisionResult()) > 0
        assert met[n] or not hit, n
    assert 0.1 < met.mean() < 0.9


def test_posed_obstacles_block_what_their_meshes_moved_into_the_frame_would(cube):
    """The gripper against other objects posed by their own BVHs (each built once a scene)
    blocks the very orientations that the objects' meshes moved into the grasps' frame and
    joined into one mesh do (how every object was tested before)."""
    from gpnet_datagen.workers.grasps.hinge import (
        Obstacle,
        mesh_bvh,
        object_collisions,
        obstacle_collisions,
    )

    frames = hinge_frames(cube.grasps.centres, cube.grasps.axes, GRIPPER.num_hinge_steps)
    mesh = trimesh.Trimesh(cube.vertices, cube.faces, process=False)
    bvh = mesh_bvh(mesh)
    rng = np.random.default_rng(7)
    s = side(cube)
    blocked_any = 0
    for _ in range(6):
        poses = []
        for _ in range(2):
            T = np.eye(4)
            T[:3, :3] = trimesh.transformations.random_rotation_matrix(rng.random(3))[:3, :3]
            direction = rng.normal(size=3)
            T[:3, 3] = direction / np.linalg.norm(direction) * rng.uniform(0.9, 1.6) * s
            poses.append(T)
        joined = trimesh.util.concatenate([mesh.copy().apply_transform(T) for T in poses])
        expected = object_collisions(joined, frames, GRIPPER)
        posed = obstacle_collisions([Obstacle.of(mesh, bvh, T) for T in poses], frames, GRIPPER)
        assert np.array_equal(posed, expected)
        blocked_any += int(expected.any() and not expected.all())
    assert blocked_any >= 3  # the poses block some orientations and leave others
