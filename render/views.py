"""The one view loop: any scene (a lone object in a stable pose on the open table, a clutter
scene, a furniture unit's) rendered from its cameras, with its label rows (SPEC §6-§7, §9,
§10).

A scene's views come from :func:`scene_views`: its world is built once
(:func:`render_world`), its objects' grasps placed once (:func:`placed_grasps`), then for
each view a camera (from the caller's ``camera_at``), depth and instance map, label rows and
the validated record. Where the cameras stand is the only thing that differs by kind of
scene: :func:`pose_cameras` (SPEC §6, about the object), :func:`region_cameras` (§9, about
the region) and :func:`head_cameras` (§10, from a robot's head).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator

import numpy as np
import trimesh

from gpnet_datagen.render.cameras import Camera, sample_camera
from gpnet_datagen.render.depth import DepthRenderer, RayCastRenderer
from gpnet_datagen.render.head_cameras import head_camera
from gpnet_datagen.render.labels import PlacedGrasps, views_labels
from gpnet_datagen.render.tinyrenderer import TinyRenderer
from gpnet_datagen.render.world import RenderWorld
from gpnet_datagen.schemas.config import CameraConfig, FurnitureConfig, RenderConfig, SceneConfig
from gpnet_datagen.schemas.records import ObjectAnnotation
from gpnet_datagen.schemas.scenes import SceneRecord, pose_scene
from gpnet_datagen.schemas.views import LabelRows, ViewRecord
from gpnet_datagen.workers.scenes.furniture import Unit
from gpnet_datagen.workers.seeding import object_rng, scene_checksum
from gpnet_datagen.workers.timing import timed

log = logging.getLogger(__name__)

CameraAt = Callable[[int], Camera]  # view index -> that view's camera
# views rendered and labelled together (their table depth in one pass, their contacts
# projected in one; 10 views' images are 18 MB)
RENDER_BATCH = 10
# (world, camera, depth, instance) of each view just rendered, outside the clock (the bench's
# floors measure the same rays and images)
Observer = Callable[[RenderWorld, Camera, np.ndarray, np.ndarray], None]


def scene_views(
    scene: SceneRecord,
    records: list[ObjectAnnotation],
    camera_at: CameraAt,
    count: int,
    config: RenderConfig,
    renderer: DepthRenderer,
    group_id: str,
    pose_index: int = 0,
    floor: tuple[float, tuple[float, float]] | None = None,
    clock: dict[str, float] | None = None,
    observe: Observer | None = None,
    mesh: trimesh.Trimesh | None = None,
) -> Iterator[ViewRecord]:
    """``count`` validated views of ``scene`` (``records`` its objects' annotations, in scene
    order), one at a time, so that a writer can encode each and let it go.

    ``floor`` (z, (x, y) size) is the plane under everything: the open table's top by
    default; the room floor at z = 0 under a unit. ``clock`` (optional) gathers the seconds of
    "render" (cameras included), "labels" and "validate"; ``observe`` (optional) is shown each
    view's world, camera and images. ``mesh`` (optional): a lone object's mesh in its own
    frame, built once by a caller that renders it in several poses, so that the renderer
    keeps one embree scene and one hull of it for all of them."""
    if floor is None:
        floor = (scene.support_z, config.table_size)
    world = render_world(scene, records, floor, mesh)
    objects = placed_grasps(scene, records)
    for start in range(0, count, RENDER_BATCH):
        indices = range(start, min(start + RENDER_BATCH, count))
        with timed(clock, "render"):
            cameras = [camera_at(view_index) for view_index in indices]
            images = renderer.render_views(world, cameras)
        depths, instances = [d for d, _ in images], [i for _, i in images]
        if observe is not None:
            for camera, depth, instance in zip(cameras, depths, instances, strict=True):
                observe(world, camera, depth, instance)
        with timed(clock, "labels"):
            labelled = views_labels(objects, cameras, depths, instances, config)
        for view_index, camera, depth, instance, (labels, dropped) in zip(
            indices, cameras, depths, instances, labelled, strict=True
        ):
            with timed(clock, "validate"):
                view = rendered_view(
                    group_id, pose_index, view_index, camera, depth, instance, labels, dropped,
                    scene_index=pose_index,
                )  # fmt: skip
            yield view


def render_world(
    scene: SceneRecord,
    records: list[ObjectAnnotation],
    floor: tuple[float, tuple[float, float]],
    mesh: trimesh.Trimesh | None = None,
) -> RenderWorld:
    """What the renderer casts against: a lone object's mesh in its own frame (``mesh``
    where given: :func:`object_mesh` of it), placed by its pose (the rays move, not its
    vertices); several objects' meshes placed in the world as one mesh, then a unit's boxes
    (instance 0: SPEC §10, not an object)."""
    if len(records) == 1 and not len(scene.support_boxes):
        (record,) = records
        mesh = object_mesh(record) if mesh is None else mesh
        return RenderWorld(mesh, scene.T_world_object[0], floor[0], floor[1])
    mesh, face_instance = scene_mesh(records, scene.T_world_object, scene.support_boxes)
    return RenderWorld(mesh, np.eye(4), floor[0], floor[1], face_instance)


def object_mesh(record: ObjectAnnotation) -> trimesh.Trimesh:
    """A lone object's mesh in its own frame, as the renderer casts against it."""
    return trimesh.Trimesh(record.vertices, record.faces, process=False)


def scene_mesh(
    records: list[ObjectAnnotation],
    T_world_object: np.ndarray,
    boxes: np.ndarray | None = None,
) -> tuple[trimesh.Trimesh, np.ndarray]:
    """Every object's mesh placed in the world as one mesh, then a furniture unit's boxes
    (U, 2, 3) world min/max corners, if any; and the instance of each face (F,) uint16: k for
    the k-th object, 0 for the unit (SPEC §10: not an object)."""
    meshes = [
        trimesh.Trimesh(r.vertices, r.faces, process=False).apply_transform(T)
        for r, T in zip(records, T_world_object, strict=True)
    ]
    sizes = [len(m.faces) for m in meshes]
    instance = np.repeat(np.arange(1, len(meshes) + 1, dtype=np.uint16), sizes)
    if boxes is not None and len(boxes):
        units = [trimesh.creation.box(bounds=np.asarray(b, dtype=np.float64)) for b in boxes]
        meshes += units
        instance = np.concatenate([instance, np.zeros(sum(len(u.faces) for u in units), np.uint16)])
    return trimesh.util.concatenate(meshes), instance


def placed_grasps(scene: SceneRecord, records: list[ObjectAnnotation]) -> list[PlacedGrasps]:
    """Each object's grasps with the scene's flags, instance k for the k-th object."""
    return [
        PlacedGrasps(
            grasps=record.grasps,
            T_world_object=scene.T_world_object[k - 1],
            free=scene.free[scene.object_rows(k)],
            positive=scene.positive[scene.object_rows(k)],
            step_deg=scene.step_deg,
            index=k,
        )
        for k, record in enumerate(records, start=1)
    ]


def rendered_view(
    group_id: str,
    pose_index: int,
    view_index: int,
    camera: Camera,
    depth: np.ndarray,
    instance: np.ndarray,
    labels: LabelRows,
    dropped: int,
    scene_index: int = 0,
) -> ViewRecord:
    """The validated record of a view just rendered: its images (depth (H, W) float32,
    instance (H, W) uint16, fresh arrays of the caller's) are frozen and held, not copied."""
    depth.flags.writeable = instance.flags.writeable = False
    return ViewRecord(
        group_id=group_id,
        scene_index=scene_index,
        pose_index=pose_index,
        view_index=view_index,
        depth=depth,
        instance=instance,
        intrinsics=camera.intrinsics,
        T_world_camera=camera.T_world_camera,
        labels=labels,
        depth_rule_dropped=dropped,
    )


def view_rng(seed: int, checksum: str, pose_index: int, view_index: int) -> np.random.Generator:
    """The generator of one view of a lone object: any view can be rebuilt alone, in any
    order."""
    return object_rng(seed, checksum, f"view/{pose_index}/{view_index}")


def pose_cameras(
    record: ObjectAnnotation, pose_index: int, cameras: CameraConfig, seed: int, table_z: float
) -> CameraAt:
    """SPEC §6: the cameras of an object in stable pose ``pose_index``, about its origin.

    Each view's camera comes from its own generator (:func:`view_rng`), so any view can be
    rebuilt alone; the pose's ``cameras.views_per_pose`` cameras are drawn together when the
    first is asked for, one after another while their code and numbers are in the caches (a
    camera drawn between two renders took several times as long as one of a batch)."""
    origin = record.stable_poses.transforms[pose_index][:2, 3]
    drawn: dict[int, Camera] = {}

    def draw(view_index: int) -> Camera:
        rng = view_rng(seed, record.checksum, pose_index, view_index)
        return sample_camera(cameras, rng, origin, table_z)

    def camera_at(view_index: int) -> Camera:
        if not drawn and view_index < cameras.views_per_pose:
            drawn.update((i, draw(i)) for i in range(cameras.views_per_pose))
        return drawn[view_index] if view_index in drawn else draw(view_index)

    return camera_at


def region_cameras(
    scene: SceneRecord, cameras: CameraConfig, scenes: SceneConfig, seed: int
) -> CameraAt:
    """SPEC §9: §6's camera bounds with the scene's look-at offset about the region's
    centre on the open table."""
    bounds = cameras.model_copy(update={"lookat_offset": scenes.lookat_offset})
    centre = np.asarray(scene.region_center)

    def camera_at(view_index: int) -> Camera:
        return sample_camera(
            bounds, scene_view_rng(seed, scene, view_index), centre, scene.support_z
        )

    return camera_at


def head_cameras(
    scene: SceneRecord,
    cameras: CameraConfig,
    scenes: SceneConfig,
    furniture: FurnitureConfig,
    seed: int,
) -> CameraAt:
    """SPEC §10: cameras on a robot's head in front of the scene's furniture unit."""
    unit = scene_unit(scene)

    def camera_at(view_index: int) -> Camera:
        rng = scene_view_rng(seed, scene, view_index)
        return head_camera(unit, furniture, cameras, scenes.lookat_offset, rng)

    return camera_at


def scene_view_rng(seed: int, scene: SceneRecord, view_index: int) -> np.random.Generator:
    """The generator of one view of a clutter scene."""
    return object_rng(seed, scene_checksum(scene.scene_id), f"view/{view_index}")


def scene_unit(scene: SceneRecord) -> Unit:
    """The furniture unit a scene record on a unit describes."""
    boxes = scene.support_boxes
    return Unit(
        kind=scene.support,
        boxes=boxes,
        surface_z=scene.support_z,
        region_size=scene.region_size,
        headroom=np.inf if scene.support_headroom is None else scene.support_headroom,
        front_x=float(boxes[:, 1, 0].max()),
        params=dict(scene.support_params),
    )


def iter_views(
    record: ObjectAnnotation,
    cameras: CameraConfig,
    config: RenderConfig,
    seed: int,
    table_z: float,
    clock: dict[str, float] | None = None,
    renderer: DepthRenderer | None = None,
    observe: Observer | None = None,
) -> Iterator[ViewRecord]:
    """The paper's views of ``record``: each stable pose is a scene of one object on the open
    table, ``cameras.views_per_pose`` views of it, pose by pose. ``renderer`` (optional, kept
    by the caller) replaces the one of ``config.renderer``; the TinyRenderer baseline renders
    these lone objects only. ``clock`` and ``observe`` as :func:`scene_views`'."""
    tiny = None
    if renderer is None:
        if config.renderer == "tinyrenderer":
            renderer = tiny = TinyRenderer(config.near, config.far)
        else:
            renderer = RayCastRenderer()
    mesh = object_mesh(record)  # one for every pose: one embree scene, one hull
    try:
        for p in range(len(record.stable_poses)):
            scene = pose_scene(record, p, table_z)
            camera_at = pose_cameras(record, p, cameras, seed, table_z)
            yield from scene_views(
                scene, [record], camera_at, cameras.views_per_pose, config, renderer,
                record.object_id, pose_index=p, clock=clock, observe=observe, mesh=mesh,
            )  # fmt: skip
            log.debug("%s: pose %d rendered", record.object_id, p)
    finally:
        if tiny is not None:
            tiny.close()


def render_views(
    record: ObjectAnnotation,
    cameras: CameraConfig,
    config: RenderConfig,
    seed: int,
    table_z: float,
) -> list[ViewRecord]:
    """``cameras.views_per_pose`` validated views for every stable pose of ``record``."""
    return list(iter_views(record, cameras, config, seed, table_z))


def render_scene_views(
    scene: SceneRecord,
    records: list[ObjectAnnotation],
    cameras: CameraConfig,
    scenes: SceneConfig,
    config: RenderConfig,
    seed: int,
    furniture: FurnitureConfig | None = None,
    clock: dict[str, float] | None = None,
) -> list[ViewRecord]:
    """``scenes.views_per_scene`` validated views of a clutter scene (``records`` in its
    order): on the open table from §6's cameras about the region, on a furniture unit from a
    robot's head (SPEC §10), the unit's pixels instance 0 and the room floor at z = 0."""
    furniture = furniture or FurnitureConfig()
    if scene.support == "table":
        camera_at = region_cameras(scene, cameras, scenes, seed)
        floor = (scene.support_z, config.table_size)
    else:
        camera_at = head_cameras(scene, cameras, scenes, furniture, seed)
        floor = (0.0, furniture.floor_size)
    views = scene_views(
        scene, records, camera_at, scenes.views_per_scene, config, RayCastRenderer(),
        scene.scene_id, floor=floor, clock=clock,
    )  # fmt: skip
    return list(views)
