"""Each object's grasps in a scene: the hinge orientations free of the other objects and of
the support as well as of the object itself (SPEC §9).

Frames: every object's grasps and hinge frames stay in its own object frame; the other
objects are brought into it with their settled poses ``T_world_object``.
"""

from __future__ import annotations

from collections.abc import Callable

import fcl
import numpy as np
import trimesh

from gpnet_datagen.schemas.config import GripperConfig
from gpnet_datagen.schemas.records import ObjectAnnotation
from gpnet_datagen.workers.grasps.gripper import box_corners, gripper_boxes, wrist_box
from gpnet_datagen.workers.grasps.hinge import (
    Obstacle,
    hinge_frames,
    mesh_bvh,
    object_collisions,
    obstacle_collisions,
    table_collisions,
)
from gpnet_datagen.workers.hands.hand import HandModel
from gpnet_datagen.workers.hands.hand_collision import box_collisions, sweep_hand
from gpnet_datagen.workers.scenes.box_overlap import boxes_overlap


def scene_free(
    records: list[ObjectAnnotation],
    T_world_object: np.ndarray,
    gripper: GripperConfig,
    support_z: float,
    support_boxes: np.ndarray | None = None,
    wrist_size: tuple[float, float, float] | None = None,
    hand: HandModel | None = None,
    bvh_of: Callable[[int], fcl.BVHModel] | None = None,
) -> list[np.ndarray]:
    """Per object k its collision-free orientations (G_k, H) bool in the scene: free of
    itself (its annotation's ``object_free``), of every other object (python-fcl, box against
    triangles, swept along the approach as SPEC §5) and of the support top at ``support_z``
    (closed form; an approach that starts below the top is never free). On a furniture unit
    (SPEC §10) also free of every box of ``support_boxes`` (U, 2, 3) world min/max corners,
    for the swept gripper and the swept wrist proxy of ``wrist_size`` (closed form).

    records : the K objects' annotations, in scene order; T_world_object : (K, 4, 4) settled.
    With ``hand`` (a robot description's, SPEC §12) its swept hulls at each grasp's opening
    are tested instead of the boxes, the same way. ``bvh_of`` gives object k's BVH of its
    triangles (:func:`workers.grasps.hinge.mesh_bvh`) where a caller keeps them between scenes.
    """
    meshes = [trimesh.Trimesh(r.vertices, r.faces, process=False) for r in records]
    vertices = [np.asarray(r.vertices, np.float64) for r in records]
    bvhs: dict[int, fcl.BVHModel] = {}

    def bvh(j: int) -> fcl.BVHModel:
        if j not in bvhs:
            bvhs[j] = bvh_of(j) if bvh_of is not None else mesh_bvh(meshes[j])
        return bvhs[j]

    swept = gripper_boxes(gripper, gripper.approach_distance, gripper.clearance)
    reach = float(np.linalg.norm(box_corners(swept).reshape(-1, 3), axis=-1).max())
    out = []
    for k, record in enumerate(records):
        grasps = record.grasps
        frames = hinge_frames(grasps.centres, grasps.axes, gripper.num_hinge_steps)
        hulls = None
        if hand is not None:
            wrist = wrist_size if support_boxes is not None else None
            hulls = sweep_hand(hand, grasps.widths, gripper, wrist)
            reach = hulls.reach()
        free = record.hinge.object_free.copy()
        free &= ~table_collisions(frames, T_world_object[k][None], gripper, support_z, hulls)[0]
        if support_boxes is not None and len(grasps) and hulls is not None:
            free &= ~box_collisions(T_world_object[k] @ frames, hulls, support_boxes)
        elif support_boxes is not None and len(grasps):
            free &= ~unit_collisions(T_world_object[k] @ frames, gripper, support_boxes, wrist_size)
        T_object_world = np.linalg.inv(T_world_object[k])
        # the others where this object's grasps are: their poses in its frame
        others = {j: T_object_world @ T_world_object[j] for j in range(len(records)) if j != k}
        if others and len(grasps):
            bounds = np.array([_bounds(vertices[j], T) for j, T in others.items()])  # (K-1, 2, 3)
            # broad phase: a grasp whose whole swept gripper cannot reach the others' bounds
            low, high = bounds[:, 0].min(axis=0), bounds[:, 1].max(axis=0)
            gap = np.linalg.norm(
                np.maximum(0.0, np.maximum(low - grasps.centres, grasps.centres - high)), axis=-1
            )
            near = np.flatnonzero(gap <= reach)
            # only what is still free can be blocked by the others, and only where a swept
            # box meets one of their bounding boxes (else it meets none of their triangles
            # and its centre lies in none of them)
            reached = free[near]
            if hulls is None:
                reached[reached] = _meets_bounds(frames[near][reached], swept, bounds)
            if reached.any() and hulls is None:
                # each other object's own BVH, made once a scene, posed in this frame
                obstacles = [Obstacle.of(meshes[j], bvh(j), T) for j, T in others.items()]
                blocked = obstacle_collisions(obstacles, frames[near], gripper, where=reached)
                free[near] &= ~blocked
            elif reached.any():
                other = trimesh.util.concatenate(
                    [meshes[j].copy().apply_transform(T) for j, T in others.items()]
                )
                blocked = object_collisions(
                    other, frames[near], gripper, where=reached, swept=hulls.subset(near)
                )
                free[near] &= ~blocked
        out.append(free)
    return out


def _bounds(vertices: np.ndarray, T: np.ndarray) -> np.ndarray:
    """(2, 3) min and max corners of ``vertices`` (n, 3) moved by T (4, 4)."""
    moved = vertices @ T[:3, :3].T + T[:3, 3]
    return np.stack([moved.min(axis=0), moved.max(axis=0)])


def _meets_bounds(frames: np.ndarray, boxes: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """Whether any of the swept ``boxes`` (B, 2, 3), grasp frame, at ``frames`` (N, 4, 4)
    meets any of the axis-aligned ``bounds`` (U, 2, 3) min/max corners in the frames' own
    frame: (N,) bool, by the separating axis test (touching counts)."""
    rotation, origin = frames[:, :3, :3], frames[:, :3, 3]
    met = np.zeros(len(frames), dtype=bool)
    for low, high in boxes:
        centres = origin + rotation @ ((low + high) / 2.0)
        halves = np.broadcast_to((high - low) / 2.0, centres.shape)
        met |= boxes_overlap(centres, rotation, halves, bounds[:, 0], bounds[:, 1]).any(axis=-1)
    return met


def unit_collisions(
    frames: np.ndarray,
    gripper: GripperConfig,
    boxes: np.ndarray,
    wrist_size: tuple[float, float, float] | None,
) -> np.ndarray:
    """Whether the swept gripper (and wrist proxy) at world grasp frames (G, H, 4, 4) meets
    any of ``boxes`` (U, 2, 3): (G, H) bool, by the separating axis test."""
    swept = gripper_boxes(gripper, gripper.approach_distance, gripper.clearance)
    if wrist_size is not None:
        swept = np.concatenate([swept, wrist_box(gripper, wrist_size, gripper.approach_distance)])
    rotation = frames[..., :3, :3]  # (G, H, 3, 3)
    centres = frames[..., None, :3, 3] + np.einsum("ghij,bj->ghbi", rotation, swept.mean(axis=1))
    shape = centres.shape[:3]
    hit = boxes_overlap(
        centres.reshape(-1, 3),
        np.broadcast_to(rotation[:, :, None], (*shape, 3, 3)).reshape(-1, 3, 3),
        np.broadcast_to((swept[:, 1] - swept[:, 0]) / 2.0, (*shape, 3)).reshape(-1, 3),
        boxes[:, 0],
        boxes[:, 1],
    )
    return hit.any(axis=-1).reshape(shape).any(axis=-1)
