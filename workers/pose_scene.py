"""A lone object in one of its stable poses on the open table: the smallest scene."""

from __future__ import annotations

import numpy as np

from gpnet_datagen.schemas.records import ObjectAnnotation
from gpnet_datagen.schemas.scenes import SceneRecord, pose_scene_id


def pose_scene(record: ObjectAnnotation, pose_index: int, table_z: float) -> SceneRecord:
    """The scene of ``record`` alone in stable pose ``pose_index`` on the table at ``table_z``:
    its grasps' flags are the hinge's in that pose (SPEC §5: free of the object and the
    table), its region the object's origin."""
    T_world_object = record.stable_poses.transforms[pose_index]
    hinge = record.hinge
    return SceneRecord(
        scene_id=pose_scene_id(record.object_id, pose_index),
        seed=record.seed,
        mode="single",
        requested=1,
        redraws=0,
        removed=(),
        support="table",
        support_z=table_z,
        region_center=(float(T_world_object[0, 3]), float(T_world_object[1, 3])),
        region_size=(0.0, 0.0),
        step_deg=hinge.step_deg,
        object_ids=(record.object_id,),
        T_world_object=T_world_object[None],
        grasp_offsets=np.array([0, len(record.grasps)], dtype=np.int64),
        free=hinge.free[pose_index],
        positive=hinge.positive[pose_index],
    )
