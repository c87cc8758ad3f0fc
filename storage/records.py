"""Rebuilding validated records from what a store holds."""

from __future__ import annotations

from typing import Any

import numpy as np
import zarr

from gpnet_datagen.schemas.records import (
    GRASP_ARRAYS,
    HINGE_ARRAYS,
    SETTLE_ARRAYS,
    CollisionTable,
    GraspTable,
    HingeTable,
    ObjectAnnotation,
    SettleTable,
    StablePoseTable,
)
from gpnet_datagen.schemas.scenes import SceneRecord, unpack_free
from gpnet_datagen.schemas.views import LabelRows, ViewRecord
from gpnet_datagen.storage.layout import DEPTH_UNIT
from gpnet_datagen.storage.packed import packed_arrays


def object_record(group: zarr.Group) -> ObjectAnnotation:
    """The :class:`ObjectAnnotation` stored in an object's group (validated again)."""
    attrs: dict[str, Any] = dict(group.attrs["record"])  # type: ignore[arg-type]
    step = attrs.pop("hinge_step_deg")
    method = attrs.pop("collision_method")
    outward = attrs.pop("collision_outward_error")
    volume_ratio = attrs.pop("collision_volume_ratio", 0.0)  # 0: a store made before 0.2

    tables = packed_arrays(group)  # every array of the record, in one read

    def read(name: str) -> np.ndarray:
        if name not in tables:
            raise KeyError(f"{group.path}: the record has no array {name}")
        return tables[name]

    return ObjectAnnotation(
        **attrs,
        vertices=read("mesh/vertices"),
        faces=read("mesh/faces"),
        stable_poses=StablePoseTable(
            transforms=read("stable_poses/transforms"),
            probabilities=read("stable_poses/probabilities"),
        ),
        collision=CollisionTable(
            vertices=read("collision/vertices"),
            offsets=read("collision/offsets"),
            method=method,
            outward_error=outward,
            volume_ratio=volume_ratio,
        ),
        settle=(
            SettleTable(**{k: read(f"settle/{k}") for k in SETTLE_ARRAYS})
            if "settle/kept" in tables
            else None  # a store made before 0.2
        ),
        grasps=GraspTable(**{k: read(f"grasps/{k}") for k in GRASP_ARRAYS}),
        hinge=HingeTable(
            **{k: read(f"hinge/{k}") for k in HINGE_ARRAYS},
            step_deg=step,
        ),
    )


def view_record(
    group_id: str,
    pose_index: int,
    view_index: int,
    depth_steps: np.ndarray,
    instance: np.ndarray,
    intrinsics: np.ndarray,
    T_world_camera: np.ndarray,
    rows: dict[str, np.ndarray],
) -> ViewRecord:
    """A :class:`ViewRecord` from one stored view (validated again)."""
    return ViewRecord(
        group_id=group_id,
        pose_index=pose_index,
        view_index=view_index,
        depth=depth_steps.astype(np.float32) * np.float32(DEPTH_UNIT),
        instance=instance,
        intrinsics=intrinsics,
        T_world_camera=T_world_camera,
        labels=LabelRows(**rows),
    )


def scene_records(group: zarr.Group) -> list[SceneRecord]:
    """The :class:`SceneRecord` s stored in a scene group, in order (validated again)."""
    scalars: list[dict[str, Any]] = list(group.attrs["scenes"])  # type: ignore[arg-type]
    tables = packed_arrays(group)
    try:
        objects, poses = tables["scene/objects"], tables["scene/T_world_object"]
        grasps, positive = tables["grasps/offsets"], tables["grasps/positive"]
        packed = tables["grasps/free"]
        boxes, box_offsets = tables["support/boxes"], tables["support/offsets"]
    except KeyError as err:
        raise KeyError(f"{group.path}: the scene group has no array {err}") from None
    if len(objects) != len(scalars) + 1 or len(box_offsets) != len(scalars) + 1:
        raise ValueError("scene group: its tables do not hold one row per scene")
    out = []
    for s, attrs in enumerate(scalars):
        first, last = int(objects[s]), int(objects[s + 1])
        rows = slice(int(grasps[first]), int(grasps[last]))
        steps = round(360.0 / float(attrs["step_deg"]))
        out.append(
            SceneRecord(
                **attrs,
                T_world_object=poses[first:last],
                grasp_offsets=(grasps[first : last + 1] - grasps[first]).astype(np.int64),
                free=unpack_free(packed[rows], steps),
                positive=positive[rows],
                support_boxes=boxes[int(box_offsets[s]) : int(box_offsets[s + 1])],
            )
        )
    return out
