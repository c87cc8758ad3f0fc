"""Views of an annotated object: cameras, depth and mask, label rows (SPEC §6-§7)."""

from __future__ import annotations

import logging
from collections.abc import Iterator

import numpy as np
import trimesh

from gpnet_datagen.render.cameras import Camera, sample_camera
from gpnet_datagen.render.depth import DepthRenderer, RayCastRenderer
from gpnet_datagen.render.labels import PlacedGrasps, scene_labels
from gpnet_datagen.render.scene import Scene
from gpnet_datagen.render.tinyrenderer import TinyRenderer
from gpnet_datagen.schemas.config import CameraConfig, RenderConfig
from gpnet_datagen.schemas.records import ObjectAnnotation
from gpnet_datagen.schemas.views import LabelRows, ViewRecord
from gpnet_datagen.workers.seeding import object_rng

log = logging.getLogger(__name__)


def view_rng(seed: int, checksum: str, pose_index: int, view_index: int) -> np.random.Generator:
    """The generator of one view: any view can be rebuilt alone, in any order."""
    return object_rng(seed, checksum, f"view/{pose_index}/{view_index}")


def render_views(
    record: ObjectAnnotation,
    cameras: CameraConfig,
    config: RenderConfig,
    seed: int,
    table_z: float,
) -> list[ViewRecord]:
    """``cameras.views_per_pose`` validated views for every stable pose of ``record``."""
    return list(iter_views(record, cameras, config, seed, table_z))


def rendered_view(
    group_id: str,
    pose_index: int,
    view_index: int,
    camera: Camera,
    depth: np.ndarray,
    instance: np.ndarray,
    labels: LabelRows,
    dropped: int,
) -> ViewRecord:
    """The validated record of a view just rendered: its images (depth (H, W) float32,
    instance (H, W) uint16, fresh arrays of the caller's) are frozen and held, not copied."""
    depth.flags.writeable = instance.flags.writeable = False
    return ViewRecord(
        object_id=group_id,
        pose_index=pose_index,
        view_index=view_index,
        depth=depth,
        instance=instance,
        intrinsics=camera.intrinsics,
        T_world_camera=camera.T_world_camera,
        labels=labels,
        depth_rule_dropped=dropped,
    )


def iter_views(
    record: ObjectAnnotation,
    cameras: CameraConfig,
    config: RenderConfig,
    seed: int,
    table_z: float,
) -> Iterator[ViewRecord]:
    """The views of :func:`render_views`, one at a time, pose by pose (so that a writer can
    encode each and let it go)."""
    mesh = trimesh.Trimesh(record.vertices, record.faces, process=False)
    renderer: DepthRenderer
    tiny = TinyRenderer(config.near, config.far) if config.renderer == "tinyrenderer" else None
    renderer = tiny if tiny is not None else RayCastRenderer()
    try:
        for pose_index, T_world_object in enumerate(record.stable_poses.transforms):
            scene = Scene(mesh, T_world_object, table_z, config.table_size)
            placed = [PlacedGrasps.in_pose(record, pose_index)]  # one per pose: its tables
            for view_index in range(cameras.views_per_pose):
                rng = view_rng(seed, record.checksum, pose_index, view_index)
                camera = sample_camera(cameras, rng, T_world_object[:2, 3], table_z)
                depth, instance = renderer.render_instances(scene, camera)
                labels, dropped = scene_labels(placed, camera, depth, instance, config)
                yield rendered_view(
                    record.object_id,
                    pose_index,
                    view_index,
                    camera,
                    depth,
                    instance,
                    labels,
                    dropped,
                )
            log.debug("%s: pose %d rendered", record.object_id, pose_index)
    finally:
        if tiny is not None:
            tiny.close()
