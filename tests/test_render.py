"""Cameras, depth renderers and label projection (SPEC §6-§7)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pybullet_data
import pytest
import trimesh

from conftest import catalogue_urdf
from gpnet_datagen.render import render_views
from gpnet_datagen.render.cameras import Camera, look_at_pose, pixel_rays, project, sample_camera
from gpnet_datagen.render.depth import RayCastRenderer
from gpnet_datagen.render.labels import project_labels
from gpnet_datagen.render.tinyrenderer import TinyRenderer
from gpnet_datagen.render.world import RenderWorld
from gpnet_datagen.schemas import (
    AnnotationConfig,
    CameraConfig,
    GraspTable,
    ObjectAnnotation,
    RenderConfig,
)
from gpnet_datagen.workers import annotate_object
from gpnet_datagen.workers.grasps.hinge import approach_directions

CAMERAS = CameraConfig()
RENDER = RenderConfig()


@pytest.fixture(scope="module")
def record() -> ObjectAnnotation:
    return annotate_object(catalogue_urdf(1), AnnotationConfig(), seed=3)


@pytest.fixture(scope="module")
def views(record):
    return render_views(record, CAMERAS.model_copy(update={"views_per_pose": 3}), RENDER, 3, 0.0)


def camera_of(view) -> Camera:
    return Camera(view.intrinsics, view.T_world_camera, view.depth.shape[1], view.depth.shape[0])


def test_cameras_follow_vgq_cnn_sampling():
    rng = np.random.default_rng(0)
    origin = np.array([0.02, -0.01])
    for _ in range(200):
        cam = sample_camera(CAMERAS, rng, origin, table_z=0.0)
        pose = cam.T_world_camera
        position, axis = pose[:3, 3], pose[:3, 2]
        target = position + axis * (-position[2] / axis[2])  # optical axis meets the table
        assert np.all(np.abs(target[:2] - origin) <= CAMERAS.lookat_offset + 1e-12)
        assert 0.4 <= np.linalg.norm(position - target) <= 1.1
        polar = math.degrees(math.acos((position - target)[2] / np.linalg.norm(position - target)))
        assert 0.0 <= polar <= 70.0 + 1e-9
        assert abs(pose[2, 0]) < 1e-12  # no roll: the image x-axis stays horizontal
        assert pose[2, 1] <= 1e-12  # image y points down, away from the table normal
        np.testing.assert_allclose(pose[:3, :3].T @ pose[:3, :3], np.eye(3), atol=1e-12)
        assert np.linalg.det(pose[:3, :3]) == pytest.approx(1.0)
        k = cam.intrinsics
        assert k[0, 0] == k[1, 1] and 525 <= k[0, 0] <= 535
        assert 318 <= k[0, 2] <= 322 and 238 <= k[1, 2] <= 242
        assert (cam.width, cam.height) == (640, 480)
    same = [sample_camera(CAMERAS, np.random.default_rng(9), origin, 0.0) for _ in range(2)]
    np.testing.assert_array_equal(same[0].T_world_camera, same[1].T_world_camera)


def test_pinhole_projection_by_hand():
    k = np.array([[530.0, 0, 320.5], [0, 530.0, 240.25], [0, 0, 1]])
    point = np.array([[0.1, -0.05, 0.8]])
    np.testing.assert_allclose(project(point, k), [[320.5 + 530 * 0.125, 240.25 - 530 * 0.0625]])
    cam = Camera(k, np.eye(4), 640, 480)
    ray = pixel_rays(cam, np.array([320.5 + 66.25]), np.array([240.25 - 33.125]))
    np.testing.assert_allclose(ray[0] * 0.8, point[0])
    # integer pixel indices (signed or not) give the rays of the same pixels as floats
    expected = pixel_rays(cam, np.array([0.0, 400.0]), np.array([7.0, 0.0]))
    for dtype in (np.int64, np.uint16):
        rays = pixel_rays(cam, np.array([0, 400], dtype), np.array([7, 0], dtype))
        np.testing.assert_allclose(rays, expected, rtol=1e-6)


def test_fast_renderer_by_hand_top_down_over_a_box():
    box = trimesh.creation.box((0.05, 0.05, 0.04))
    T_world_object = np.eye(4)
    T_world_object[2, 3] = 0.02
    k = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    pose = look_at_pose(np.array([0.0, 0.0, 1.0]), np.zeros(3), 0.0)
    depth, mask = RayCastRenderer().render(
        RenderWorld(box, T_world_object, 0.0, (2.0, 2.0)), Camera(k, pose, 640, 480)
    )
    assert depth[240, 320] == pytest.approx(0.96, abs=1e-6)  # box top 4 cm above the table
    assert depth[10, 10] == pytest.approx(1.0, abs=1e-6)  # the table
    side = 500 * 0.05 / 0.96  # the box top spans 26 pixels
    assert abs(mask.sum() - side**2) < 4 * side
    assert not mask[10, 10] and mask[240, 320]


def test_the_table_depth_is_every_pixel_ray_meeting_the_table_top():
    """Per pixel, in float64: the ray meets z = table_z inside the table's edges, in front
    of the camera; else 0. Cameras that see all table, its edges across the image, the
    horizon, only the sky, and the table from below."""
    k = np.array([[400.0, 0, 320], [0, 420.0, 240], [0, 0, 1]])
    table = (0.6, 0.5)
    poses = [
        look_at_pose(np.array([0.0, 0.0, 0.32]), np.zeros(3), 0.0),  # all table
        look_at_pose(np.array([0.5, 0.2, 0.4]), np.array([0.2, 0.1, 0.0]), 0.7),  # a corner
        look_at_pose(np.array([-0.9, 0.1, 0.3]), np.array([0.0, 0.0, 0.1]), 0.2),  # the horizon
        look_at_pose(np.array([0.0, 0.0, 0.5]), np.array([0.0, 0.0, 1.0]), 0.0),  # the sky
        look_at_pose(np.array([0.1, 0.0, -0.5]), np.zeros(3), 0.0),  # from below
    ]
    box = trimesh.creation.box((0.01, 0.01, 0.01))
    u, v = np.meshgrid(np.arange(640.0), np.arange(480.0))
    seen = []
    for pose in poses:
        camera = Camera(k, pose, 640, 480)
        far = np.eye(4)
        far[:3, 3] = (50.0, 50.0, 50.0)  # the object out of view: the table alone
        depth, mask = RayCastRenderer().render(RenderWorld(box, far, 0.02, table), camera)
        rays = pixel_rays(camera, u.ravel(), v.ravel()) @ pose[:3, :3].T  # world, camera z = 1
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (0.02 - pose[2, 3]) / rays[:, 2]
        hit = pose[:3, 3] + t[:, None] * rays
        inside = (t > 0) & (np.abs(hit[:, 0]) <= 0.3) & (np.abs(hit[:, 1]) <= 0.25)
        expected = np.where(inside, t, 0.0).reshape(480, 640)
        # membership may differ only within a micrometre of an edge (float32 against float64)
        edge = np.minimum(0.3 - np.abs(hit[:, 0]), 0.25 - np.abs(hit[:, 1])).reshape(480, 640)
        differ = (depth > 0) != (expected > 0)
        assert not mask.any()
        assert np.all(np.abs(edge[differ]) < 1e-6)
        both = (depth > 0) & (expected > 0)
        np.testing.assert_allclose(depth[both], expected[both], rtol=1e-5)
        seen.append((expected > 0).mean())
    assert seen[0] == 1.0 and 0.05 < seen[1] < 0.95 and 0.05 < seen[2] < 0.95
    assert seen[3] == 0.0 and 0.05 < seen[4] < 0.95  # the plane is seen from below too


def test_a_batch_of_views_is_each_view_rendered_alone_byte_for_byte():
    """``render_views`` renders the table of a batch of cameras in one pass: each view's
    depth and instances are the bytes of that camera rendered alone, for cameras that see
    the table's edges, the horizon, only the sky and the table from below (rows cut off the
    table), and for a pair of objects with their instances, each image an array of its own;
    cameras of two image sizes in one batch are refused."""
    data = Path(pybullet_data.getDataPath())
    duck = trimesh.load(data / "duck.obj", force="mesh")
    duck.apply_scale(0.08 / max(duck.extents))
    pair = trimesh.util.concatenate([duck, duck.copy().apply_translation([0.09, 0.0, 0.0])])
    instance_of = np.repeat([1, 2], len(duck.faces)).astype("u2")
    lift = np.eye(4)
    lift[2, 3] = -duck.bounds[0, 2]
    k = np.array([[400.0, 0, 320], [0, 420.0, 240], [0, 0, 1]])
    poses = [
        look_at_pose(np.array([0.5, 0.2, 0.4]), np.array([0.2, 0.1, 0.0]), 0.7),
        look_at_pose(np.array([-0.9, 0.1, 0.3]), np.array([0.0, 0.0, 0.1]), 0.2),
        look_at_pose(np.array([0.0, 0.0, 0.5]), np.array([0.0, 0.0, 1.0]), 0.0),
        look_at_pose(np.array([0.1, 0.0, -0.5]), np.zeros(3), 0.0),
    ]
    rng = np.random.default_rng(8)
    cameras = [Camera(k, pose, 640, 480) for pose in poses]
    cameras += [sample_camera(CAMERAS, rng, np.zeros(2), 0.0) for _ in range(4)]
    for mesh, face_instance in ((duck, None), (pair, instance_of)):
        scene = RenderWorld(mesh, lift, 0.0, (0.6, 0.5), face_instance)
        renderer = RayCastRenderer()
        batch = renderer.render_views(scene, cameras)
        cut = 0
        for camera, (depth, instance) in zip(cameras, batch, strict=True):
            alone, alone_instance = RayCastRenderer().render_instances(scene, camera)
            assert depth.tobytes() == alone.tobytes()
            assert instance.tobytes() == alone_instance.tobytes()
            # arrays of their own: the view's record holds them without a copy
            assert depth.base is None and instance.base is None
            cut += bool((depth == 0).any() and (depth > 0).any())
        assert cut >= 3 and any(i.max() == 2 for _, i in batch) == (face_instance is not None)
    small = Camera(k, poses[0], 320, 240)
    with pytest.raises(ValueError, match="image size"):
        RayCastRenderer().render_views(
            RenderWorld(duck, lift, 0.0, (0.6, 0.5)), [cameras[0], small]
        )


def test_the_rays_left_out_of_a_view_all_miss():
    """The caster casts only the pixels inside the projected convex hull of each object's
    vertices: casting every pixel of the image gives the same depth and instances, for the
    concave meshes of pybullet_data (a duck, a bunny) and a scene of two objects."""
    data = Path(pybullet_data.getDataPath())
    rng = np.random.default_rng(3)
    renderer = RayCastRenderer()
    duck = trimesh.load(data / "duck.obj", force="mesh")
    bunny = trimesh.load(data / "bunny.obj", force="mesh")
    meshes = [m.apply_scale(0.08 / max(m.extents)) for m in (duck, bunny)]
    pair = trimesh.util.concatenate(
        [meshes[0], meshes[1].copy().apply_translation([0.09, 0.0, 0.0])]
    )
    instance_of = np.repeat([1, 2], [len(meshes[0].faces), len(meshes[1].faces)]).astype("u2")
    cases = [(m, None) for m in meshes] + [(pair, instance_of)]
    for mesh, face_instance in cases:
        lift = np.eye(4)
        lift[2, 3] = -mesh.bounds[0, 2]
        scene = RenderWorld(mesh, lift, 0.0, RENDER.table_size, face_instance)
        for _ in range(6):
            camera = sample_camera(CAMERAS, rng, np.zeros(2), 0.0)
            depth, instance = renderer.render_instances(scene, camera)
            v, u = (a.ravel() for a in np.mgrid[0 : camera.height, 0 : camera.width])
            directions = pixel_rays(camera, u.astype(float), v.astype(float))
            R = (camera.T_camera_world @ lift)[:3, :3]
            origin = np.linalg.inv(camera.T_camera_world @ lift)[:3, 3]
            z, triangle = renderer.caster(mesh).hits(
                np.broadcast_to(origin, directions.shape), directions @ R
            )
            shown = np.isfinite(z).reshape(depth.shape) & (instance == 0)
            table = depth > 0
            nearer = np.isfinite(z).reshape(depth.shape) & (
                ~table | (z.reshape(depth.shape) < depth)
            )
            assert not (shown & nearer).any(), "a pixel the caster left out shows the object"
            assert instance.any()
            hit = instance > 0
            np.testing.assert_allclose(depth[hit], z.reshape(depth.shape)[hit], atol=1e-5)
            if face_instance is not None:
                first = face_instance[np.maximum(triangle, 0)].reshape(depth.shape)
                assert np.array_equal(instance[hit], first[hit])


def test_the_two_renderers_agree_on_catalogue_objects():
    rng = np.random.default_rng(1)
    fast = RayCastRenderer()
    worst_depth, worst_iou = 1.0, 1.0
    with TinyRenderer(RENDER.near, RENDER.far) as tiny:
        for index in (0, 5, 13, 42):
            rec = annotate_object(catalogue_urdf(index), AnnotationConfig(), seed=0)
            mesh = trimesh.Trimesh(rec.vertices, rec.faces, process=False)
            for _ in range(3):
                pose = rec.stable_poses.transforms[rng.integers(len(rec.stable_poses))]
                scene = RenderWorld(mesh, pose, 0.0, RENDER.table_size)
                cam = sample_camera(CAMERAS, rng, pose[:2, 3], 0.0)
                d_fast, m_fast = fast.render(scene, cam)
                d_tiny, m_tiny = tiny.render(scene, cam)
                assert m_fast.sum() > 500  # the object is in view
                worst_depth = min(worst_depth, np.mean(np.abs(d_fast - d_tiny) <= 1e-3))
                worst_iou = min(worst_iou, (m_fast & m_tiny).sum() / (m_fast | m_tiny).sum())
    assert worst_depth >= 0.99
    assert worst_iou >= 0.97


def contact_pixels(record, view):
    cam = camera_of(view)
    T = cam.T_camera_world @ record.stable_poses.transforms[view.pose_index]
    contacts = record.grasps.contacts @ T[:3, :3].T + T[:3, 3]
    return contacts, project(contacts.reshape(-1, 3), cam.intrinsics).reshape(-1, 2, 2)


def test_rows_back_project_onto_their_contacts(record, views):
    assert sum(len(v.labels) for v in views) > 100
    for view in views:
        labels = view.labels
        contacts, uv = contact_pixels(record, view)
        k_inv = np.linalg.inv(view.intrinsics)
        pixel = np.c_[labels.uv, np.ones(len(labels))].astype(np.float64)
        back = (pixel @ k_inv.T) * labels.contact_depth[:, None]
        ends = contacts[labels.grasp_id]  # (R, 2, 3)
        distance = np.linalg.norm(ends - back[:, None], axis=-1).min(axis=1)
        assert np.all(distance <= 0.002)
        px = np.linalg.norm(uv[labels.grasp_id] - labels.uv[:, None], axis=-1).min(axis=1)
        assert np.all(px <= 1.0)
        assert view.mask[labels.uv[:, 1], labels.uv[:, 0]].all()
        # the TCP columns are the grasp centre's projection and depth
        centre = contacts[labels.grasp_id].mean(axis=1)
        np.testing.assert_allclose(labels.tcp_depth, centre[:, 2], rtol=1e-5)
        np.testing.assert_allclose(labels.tcp_uv, project(centre, view.intrinsics), atol=1e-3)


def mushroom():
    """A wide cap on a narrow stem: the stem's contacts hide under the cap from above."""
    stem = trimesh.creation.box((0.03, 0.03, 0.06))
    cap = trimesh.creation.box((0.10, 0.10, 0.02))
    cap.apply_translation([0, 0, 0.04])
    return trimesh.util.concatenate([stem, cap])


def test_hidden_contacts_and_contacts_outside_the_image_get_no_row():
    rec = annotate_object(mushroom(), AnnotationConfig(), seed=4)
    mesh = trimesh.Trimesh(rec.vertices, rec.faces, process=False)
    upright = int(np.argmax(rec.stable_poses.transforms[:, 2, 2]))  # cap on top
    pose = rec.stable_poses.transforms[upright]
    scene = RenderWorld(mesh, pose, 0.0, RENDER.table_size)
    k = np.array([[530.0, 0, 320], [0, 530.0, 240], [0, 0, 1]])
    hidden_seen = outside_seen = 0
    for target_x in (0.0, 0.36):  # at the object, then with it on the image edge
        position = np.array([target_x, 0.0, 0.6])
        cam = Camera(k, look_at_pose(position, np.array([target_x, 0, 0]), 0.0), 640, 480)
        depth, mask = RayCastRenderer().render(scene, cam)
        labels, _ = project_labels(rec, upright, cam, depth, mask, RENDER)
        T = cam.T_camera_world @ pose
        contacts = rec.grasps.contacts @ T[:3, :3].T + T[:3, 3]
        uv = np.round(project(contacts.reshape(-1, 3), k)).reshape(-1, 2, 2)
        inside = np.all((uv >= 0) & (uv < [640, 480]), axis=-1)
        # independent truth: a ray from the camera meets the surface before the contact
        world = trimesh.transform_points(contacts.reshape(-1, 3), cam.T_world_camera)
        posed = mesh.copy()
        posed.apply_transform(pose)
        directions = world - position
        length = np.linalg.norm(directions, axis=-1)
        hits, ray_ids, _ = posed.ray.intersects_location(
            np.tile(position, (len(world), 1)), directions / length[:, None]
        )
        first = np.full(len(world), np.inf)
        np.minimum.at(first, ray_ids, np.linalg.norm(hits - position, axis=-1))
        hidden = (first < length - 0.005).reshape(-1, 2)
        anchored = np.zeros_like(hidden)
        for row, g in enumerate(labels.grasp_id):  # both ends may share a pixel: match depth
            gap = np.abs(uv[g] - labels.uv[row]).sum(axis=-1)
            end = np.argmin(gap + 1e3 * np.abs(contacts[g, :, 2] - labels.contact_depth[row]))
            anchored[g, end] = True
        assert not np.any(anchored & hidden)
        assert not np.any(anchored & ~inside)
        hidden_seen += int((hidden & inside).sum())
        outside_seen += int((~inside).sum())
    assert hidden_seen > 10 and outside_seen > 10  # both cases were exercised


def test_row_orientation_is_the_grasp_frame_in_the_camera(record, views):
    from scipy.spatial.transform import Rotation

    for view in views:
        labels = view.labels
        cam = camera_of(view)
        R_wo = record.stable_poses.transforms[view.pose_index, :3, :3]
        quat = labels.quaternion.astype(np.float64)
        R_cg = Rotation.from_quat(quat[:, [1, 2, 3, 0]]).as_matrix()
        np.testing.assert_allclose(np.linalg.det(R_cg), 1.0, atol=1e-5)
        R_wg = cam.T_world_camera[:3, :3] @ R_cg
        contacts, uv = contact_pixels(record, view)
        for row, g in enumerate(labels.grasp_id):
            gap = np.linalg.norm(uv[g] - labels.uv[row], axis=-1)
            end = np.argmin(gap + 1e3 * np.abs(contacts[g, :, 2] - labels.contact_depth[row]))
            span = record.grasps.contacts[g, 1 - end] - record.grasps.contacts[g, end]
            x_world = R_wo @ span / np.linalg.norm(span)
            np.testing.assert_allclose(R_wg[row][:, 0], x_world, atol=1e-5)
            # z is the chosen approach: a free region's median most aligned with the view
            z_object = R_wo.T @ R_wg[row][:, 2]
            hinge = record.hinge
            p = view.pose_index
            if hinge.collision_free[p, g] and not hinge.full_circle[p, g]:
                medians = np.radians(hinge.region_medians_deg[p, g])
                medians = medians[np.isfinite(medians)]
                options = approach_directions(record.grasps.axes[g : g + 1], medians)[0]
                ray = R_wo.T @ cam.T_world_camera[:3, 2]
                best = options[np.argmax(options @ ray)]
                np.testing.assert_allclose(z_object, best, atol=1e-5)
            elif not hinge.collision_free[p, g]:
                # fallback: as close to straight down onto the table as the axis allows
                assert R_wg[row][2, 2] <= 0


def duplicated(record, epsilon_b, free_b):
    """The record with every grasp twice: copies B get their own ε and hinge flags."""
    g = record.grasps
    grasps = GraspTable(
        contacts=np.concatenate([g.contacts, g.contacts]),
        normals=np.concatenate([g.normals, g.normals]),
        axes=np.concatenate([g.axes, g.axes]),
        widths=np.concatenate([g.widths, g.widths]),
        epsilon=np.concatenate([g.epsilon, epsilon_b]),
    )
    from gpnet_datagen.workers.grasps.hinge import free_regions

    free = np.concatenate([record.hinge.free, free_b], axis=1)
    medians, counts, full = free_regions(free, record.hinge.step_deg)
    cf = free.any(axis=-1)
    hinge = type(record.hinge)(
        free=free,
        object_free=np.concatenate([record.hinge.object_free, free_b.any(axis=0)]),
        region_medians_deg=medians,
        region_counts=counts,
        full_circle=full,
        collision_free=cf,
        positive=cf & (grasps.epsilon >= record.quality_threshold)[None],
        step_deg=record.hinge.step_deg,
    )
    values = dict(record)
    values.update(grasps=grasps, hinge=hinge)
    return ObjectAnnotation(**values)


@pytest.mark.parametrize("case", ["lower-epsilon", "colliding"])
def test_one_row_per_pixel_keeps_the_highest_epsilon_times_collision_free(record, views, case):
    n = len(record.grasps)
    if case == "lower-epsilon":
        twin = duplicated(record, record.grasps.epsilon / 2, record.hinge.free)
    else:  # copies B are surer but collide in every orientation: they must lose
        eps = np.minimum(record.grasps.epsilon + 0.3, 1.0)
        twin = duplicated(record, eps, np.zeros_like(record.hinge.free))
    score = twin.grasps.epsilon[None] * twin.hinge.collision_free
    for view in views:
        cam = camera_of(view)
        labels, _ = project_labels(twin, view.pose_index, cam, view.depth, view.mask, RENDER)
        assert len(labels) == len(view.labels)  # the twins share their pixels
        ids = labels.grasp_id
        partner = np.where(ids < n, ids + n, ids - n)
        s, t = score[view.pose_index, ids], score[view.pose_index, partner]
        assert np.all((s > t) | ((s == t) & (ids < partner)))


def test_views_are_seeded_per_view_and_renderers_interchangeable(record, views):
    config = CAMERAS.model_copy(update={"views_per_pose": 3})
    again = render_views(record, config, RENDER, 3, 0.0)
    for a, b in zip(views, again, strict=True):
        np.testing.assert_array_equal(a.depth, b.depth)
        np.testing.assert_array_equal(a.labels.quaternion, b.labels.quaternion)
    # a view depends on (seed, object, pose, view) only, not on how many views are made
    fewer = render_views(record, config.model_copy(update={"views_per_pose": 1}), RENDER, 3, 0.0)
    firsts = [v for v in views if v.view_index == 0]
    for a, b in zip(firsts, fewer, strict=True):
        np.testing.assert_array_equal(a.T_world_camera, b.T_world_camera)
    other = render_views(record, config, RENDER, 4, 0.0)
    assert not np.array_equal(other[0].T_world_camera, views[0].T_world_camera)
    # the reference renderer through the same entry point gives the same labels
    tiny = render_views(
        record,
        config.model_copy(update={"views_per_pose": 1}),
        RENDER.model_copy(update={"renderer": "tinyrenderer"}),
        3,
        0.0,
    )
    for a, b in zip(firsts, tiny, strict=True):
        assert np.mean(np.abs(a.depth - b.depth) <= 1e-3) >= 0.99
        same = np.intersect1d(a.labels.grasp_id, b.labels.grasp_id)
        assert len(same) >= 0.9 * max(len(a.labels), 1)


def test_rows_on_a_depth_edge_are_dropped_rows_on_the_face_kept():
    """SPEC §7a on a cylinder seen from the side: contacts on its rim and silhouette project
    onto pixels that see the surface further away, and lose their row; contacts on the face
    turned to the camera keep theirs."""
    cylinder = trimesh.creation.cylinder(radius=0.03, height=0.08, sections=64)
    rec = annotate_object(cylinder, AnnotationConfig(), seed=2)
    mesh = trimesh.Trimesh(rec.vertices, rec.faces, process=False)
    upright = int(np.argmax(np.abs(rec.stable_poses.transforms[:, 2, 2])))
    pose = rec.stable_poses.transforms[upright]
    scene = RenderWorld(mesh, pose, 0.0, RENDER.table_size)
    k = np.array([[530.0, 0, 320], [0, 530.0, 240], [0, 0, 1]])
    top = pose[:3, 3] + [0, 0, 0.04]  # the centre of the top face
    # the eye 5 degrees above the top face: its depth changes by ~1 cm per pixel there
    camera = Camera(k, look_at_pose(top + [0.45, 0.0, 0.04], top, 0.0), 640, 480)
    depth, mask = RayCastRenderer().render(scene, camera)
    labels, dropped = project_labels(rec, upright, camera, depth, mask, RENDER)
    # independent truth from the rendering: every contact's pixel, depth and mask
    T = camera.T_camera_world @ pose
    contacts = rec.grasps.contacts @ T[:3, :3].T + T[:3, 3]
    pixel = np.round(project(contacts.reshape(-1, 3), k)).astype(int).reshape(-1, 2, 2)
    z = contacts[..., 2]
    on_mask = mask[pixel[..., 1], pixel[..., 0]]
    seen = depth[pixel[..., 1], pixel[..., 0]]
    matches = on_mask & (np.abs(seen - z) <= RENDER.visibility_tolerance)
    behind = on_mask & (seen > z + RENDER.visibility_tolerance)
    assert dropped == int(behind.sum()) > 0  # the rim's contacts see the far wall or the table
    assert len(labels) > 0
    row_depth = depth[labels.uv[:, 1], labels.uv[:, 0]]
    assert np.all(np.abs(row_depth - labels.contact_depth) <= RENDER.visibility_tolerance)
    assert set(labels.grasp_id) <= set(np.flatnonzero(matches.any(axis=1)))
    # every grasp with a contact on the face that owns its pixel alone has a row
    keys = pixel[..., 1] * 640 + pixel[..., 0]
    counts = np.bincount(keys[matches], minlength=640 * 480)
    alone = matches & (counts[keys] == 1)
    single = np.flatnonzero(alone.any(axis=1) & (matches.sum(axis=1) == 1))
    assert len(single) > 0 and set(single) <= set(labels.grasp_id)


def test_every_row_of_a_catalogue_store_matches_its_depth(tmp_path):
    """An independent check through the loader: each row's pixel shows its contact's depth
    (within the tolerance and the stored depth's 0.05 mm rounding)."""
    from conftest import write_small_store
    from gpnet_datagen.storage.checks.validate import validate_store
    from gpnet_datagen.storage.reader import open_dataset

    url = str(tmp_path / "rows.zarr")
    write_small_store(url, (1, 3))
    ds = open_dataset(url)
    rows = 0
    for i in range(len(ds)):
        sample = ds[i]
        uv = sample.labels["uv"]
        seen = sample.depth[uv[:, 1], uv[:, 0]]
        assert np.all(np.abs(seen - sample.labels["contact_depth"]) <= 0.003 + 6e-5)
        rows += len(uv)
    assert rows > 100 and validate_store(url) == []


def test_outlines_come_from_the_hull_vertices_alone():
    """The corners of a cube among points inside it are its hull vertices; flat or too few
    points have no hull and are kept whole; and a view of the duck casts the same rays from
    its hull vertices as from all its vertices, give or take the boundary's rounding."""
    from gpnet_datagen.render.depth import hull_vertices, object_rays

    rng = np.random.default_rng(5)
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    points = np.concatenate([rng.uniform(0.1, 0.9, (50, 3)), corners])
    assert {tuple(p) for p in hull_vertices(points)} == {tuple(c) for c in corners}
    flat = np.column_stack([rng.random((20, 2)), np.zeros(20)])
    three = corners[:3]
    assert hull_vertices(flat) is flat and hull_vertices(three) is three

    duck = trimesh.load(Path(pybullet_data.getDataPath()) / "duck.obj", force="mesh")
    duck.apply_scale(0.08 / max(duck.extents))
    lift = np.eye(4)
    lift[2, 3] = -duck.bounds[0, 2]
    scene = RenderWorld(duck, lift, 0.0, RENDER.table_size)
    hull = [hull_vertices(np.asarray(duck.vertices))]
    assert len(hull[0]) < len(duck.vertices) / 3
    for _ in range(5):
        camera = sample_camera(CAMERAS, rng, np.zeros(2), 0.0)
        (v_all, u_all), _, _ = object_rays(scene, camera)
        (v_hull, u_hull), _, _ = object_rays(scene, camera, hull)
        every = set(zip(v_all.tolist(), u_all.tolist(), strict=True))
        some = set(zip(v_hull.tolist(), u_hull.tolist(), strict=True))
        assert len(every ^ some) <= 0.01 * len(every)


def test_the_runs_of_a_window_are_its_marked_pixels_in_order():
    """A scene's union of hulls gives its rays from the runs of each row: the pixels and
    order of ``np.nonzero``, for random windows from empty to full, one row and one column."""
    from gpnet_datagen.render.depth import _runs

    rng = np.random.default_rng(11)
    for _ in range(200):
        h, w = rng.integers(1, 40, 2)
        window = (rng.random((h, w)) < rng.random()).astype(np.uint8)
        v, u = _runs(window, 5, 9)
        rows, columns = np.nonzero(window)
        np.testing.assert_array_equal(v, rows + 5)
        np.testing.assert_array_equal(u, columns + 9)
    full = np.ones((3, 4), np.uint8)
    assert len(_runs(full, 0, 0)[0]) == 12 and len(_runs(0 * full, 0, 0)[0]) == 0


def test_the_generators_and_cameras_are_numpy_s_own_draws():
    """object_rng's entropy handed over as one uint32 array, and sample_camera's eight draws
    in one call: the generators and cameras of SeedSequence's list form and of eight
    ``uniform`` calls, bit for bit (any other would change every store's bytes)."""
    import hashlib

    from gpnet_datagen.schemas import CameraConfig
    from gpnet_datagen.workers.seeding import object_rng

    def listed(seed: int, checksum: str, stage: str) -> np.random.Generator:
        key = int.from_bytes(hashlib.sha256(stage.encode()).digest()[:8], "little")
        words = [int(checksum[i : i + 8], 16) for i in range(0, 64, 8)]
        return np.random.default_rng(np.random.SeedSequence([seed, key, *words]))

    config = CameraConfig()
    for k in range(300):
        checksum = hashlib.sha256(str(k).encode()).hexdigest()
        seed = (k * 2654435761) % 2**40 if k % 3 == 0 else k  # a seed of 2 words too
        stage = f"view/{k % 7}/{k}"
        np.testing.assert_array_equal(
            object_rng(seed, checksum, stage).random(4), listed(seed, checksum, stage).random(4)
        )
        ours, theirs = object_rng(seed, checksum, stage), listed(seed, checksum, stage)
        origin = np.array([0.01 * k, -0.02])
        camera = sample_camera(config, ours, origin, 0.75)
        u = theirs.uniform
        distance = u(config.distance_min, config.distance_max)
        polar = np.radians(u(config.polar_min_deg, config.polar_max_deg))
        azimuth = np.radians(u(config.azimuth_min_deg, config.azimuth_max_deg))
        offset = u(-config.lookat_offset, config.lookat_offset, 2)
        focal = u(config.focal_min, config.focal_max)
        cx, cy = u(config.cx_min, config.cx_max), u(config.cy_min, config.cy_max)
        target = np.array([*(origin + offset), 0.75])
        direction = np.array(
            [np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)]
        )
        pose = look_at_pose(target + distance * direction, target, azimuth)
        np.testing.assert_array_equal(camera.T_world_camera, pose)
        np.testing.assert_array_equal(
            camera.intrinsics, [[focal, 0.0, cx], [0.0, focal, cy], [0.0, 0.0, 1.0]]
        )
