"""Views of a composed scene: cameras about the region, one ray-cast scene of every object,
instance maps from the hit triangles, label rows over every object (SPEC §9)."""

from __future__ import annotations

import math

import numpy as np
import trimesh

from gpnet_datagen.render.cameras import sample_camera
from gpnet_datagen.render.depth import RayCastRenderer
from gpnet_datagen.render.head_cameras import head_camera
from gpnet_datagen.render.labels import PlacedGrasps, scene_labels
from gpnet_datagen.render.scene import Scene
from gpnet_datagen.render.views import rendered_view
from gpnet_datagen.schemas.config import CameraConfig, FurnitureConfig, RenderConfig, SceneConfig
from gpnet_datagen.schemas.records import ObjectAnnotation
from gpnet_datagen.schemas.scenes import SceneRecord
from gpnet_datagen.schemas.views import ViewRecord
from gpnet_datagen.workers.furniture import Unit
from gpnet_datagen.workers.seeding import object_rng, scene_checksum
from gpnet_datagen.workers.timing import timed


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


def scene_cameras(scenes: SceneConfig, cameras: CameraConfig) -> CameraConfig:
    """§6's camera bounds with the scene's look-at offset about the region's centre."""
    return cameras.model_copy(update={"lookat_offset": scenes.lookat_offset})


def scene_unit(scene: SceneRecord) -> Unit | None:
    """The furniture unit a scene record describes, or None for the open table."""
    if scene.support == "table":
        return None
    boxes = scene.support_boxes
    return Unit(
        kind=scene.support,
        boxes=boxes,
        surface_z=scene.support_z,
        region_size=scene.region_size,
        headroom=math.inf if scene.support_headroom is None else scene.support_headroom,
        front_x=float(boxes[:, 1, 0].max()),
        params=dict(scene.support_params),
    )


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
    """``scenes.views_per_scene`` validated views of ``scene`` (``records`` in its order): on
    the open table from §6's cameras about the region, on a furniture unit from a robot's head
    (SPEC §10), the unit's pixels instance 0 and the floor at z = 0 beyond it. ``clock``
    (optional) gathers the seconds of "render" (cameras included), "labels" and "validate"."""
    furniture = furniture or FurnitureConfig()
    unit = scene_unit(scene)
    mesh, face_instance = scene_mesh(records, scene.T_world_object, scene.support_boxes)
    if unit is None:
        world = Scene(mesh, np.eye(4), scene.support_z, config.table_size, face_instance)
    else:
        world = Scene(mesh, np.eye(4), 0.0, furniture.floor_size, face_instance)
    objects = placed_grasps(scene, records)
    bounds = scene_cameras(scenes, cameras)
    renderer = RayCastRenderer()
    views = []
    for view_index in range(scenes.views_per_scene):
        rng = object_rng(seed, scene_checksum(scene.scene_id), f"view/{view_index}")
        with timed(clock, "render"):
            if unit is None:
                centre = np.asarray(scene.region_center)
                camera = sample_camera(bounds, rng, centre, scene.support_z)
            else:
                camera = head_camera(unit, furniture, cameras, scenes.lookat_offset, rng)
            depth, instance = renderer.render_instances(world, camera)
        with timed(clock, "labels"):
            labels, dropped = scene_labels(objects, camera, depth, instance, config)
        with timed(clock, "validate"):
            view = rendered_view(
                scene.scene_id, 0, view_index, camera, depth, instance, labels, dropped
            )
        views.append(view)
    return views
