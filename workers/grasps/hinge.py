"""Hinge orientations about the grasp axis and their collisions (SPEC §5).

Orientation h of a grasp turns the approach by ``h * step`` about the grasp x-axis from a
reference fixed in the object frame, so the same orientations serve every stable pose: the
gripper is tested against the object once (python-fcl) and against the table per pose in
closed form.
"""

from __future__ import annotations

from dataclasses import dataclass

import fcl
import numpy as np
import trimesh

from gpnet_datagen.schemas.config import GripperConfig
from gpnet_datagen.workers.frames import normalize
from gpnet_datagen.workers.grasps.gripper import box_corners, gripper_boxes
from gpnet_datagen.workers.hands.hand_collision import SweptHand, mesh_collisions, plane_collisions


def reference_approach(axes: np.ndarray) -> np.ndarray:
    """Approach at angle 0 (G, 3): the direction perpendicular to the axis closest to the
    object frame's -z, or to +x (then +y) where the axis is vertical."""
    references = []
    for ref in ([0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]):
        ref = np.array(ref)
        unit, valid = normalize(ref - np.sum(axes * ref, axis=-1, keepdims=True) * axes, 1e-6)
        references.append((unit, valid))
    (z0, ok0), (z1, ok1), (z2, _) = references
    return np.where(ok0[:, None], z0, np.where(ok1[:, None], z1, z2))


def approach_directions(axes: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Approach (grasp z) (G, K, 3) after turning the reference by ``angles`` (G, K) or (K,)
    radians, right-handed about each axis (G, 3); object frame."""
    z0 = reference_approach(axes)
    y0 = np.cross(z0, axes)
    angles = np.broadcast_to(angles, (len(axes), np.shape(angles)[-1]))
    c, s = np.cos(angles)[..., None], np.sin(angles)[..., None]
    # turning by +angle about x carries z0 towards x × z0 = -y0
    return c * z0[:, None] - s * y0[:, None]


def hinge_frames(centres: np.ndarray, axes: np.ndarray, steps: int) -> np.ndarray:
    """``T_object_grasp`` (G, H, 4, 4) for H hinge steps of 360/H degrees.

    centres, axes : (G, 3) float64, object frame. Grasp x = axis, z = approach, y = z x x.
    """
    z = approach_directions(axes, np.arange(steps) * (2.0 * np.pi / steps))
    x = np.broadcast_to(axes[:, None], z.shape)
    y = np.cross(z, x)
    frames = np.zeros((len(axes), steps, 4, 4))
    frames[..., :3, 0], frames[..., :3, 1], frames[..., :3, 2] = x, y, z
    frames[..., :3, 3] = centres[:, None]
    frames[..., 3, 3] = 1.0
    return frames


def object_collisions(
    mesh: trimesh.Trimesh,
    frames: np.ndarray,
    gripper: GripperConfig,
    where: np.ndarray | None = None,
    swept: SweptHand | None = None,
) -> np.ndarray:
    """Whether the gripper, swept along its approach, meets the object: (G, H) bool; with
    ``where`` (G, H) bool, only those orientations are tested (the others come back False).
    With ``swept`` (a robot description's hand at these G grasps, SPEC §12) that hand is
    tested (:func:`workers.hands.hand_collision.mesh_collisions`), else the box model
    (:func:`obstacle_collisions` with the mesh where the grasps are).
    """
    if swept is not None:
        return mesh_collisions(mesh.vertices, mesh.faces, frames, swept, where, mesh.contains)
    return obstacle_collisions([Obstacle.of(mesh, mesh_bvh(mesh))], frames, gripper, where)


@dataclass(frozen=True)
class Obstacle:
    """A body the swept gripper is tested against: its mesh (its own frame), the python-fcl
    BVH of its triangles (:func:`mesh_bvh`, made once however often it is posed) and
    ``T_frame_mesh`` (4, 4), its pose in the frame of the grasps tested."""

    mesh: trimesh.Trimesh
    bvh: fcl.BVHModel
    T_frame_mesh: np.ndarray

    @classmethod
    def of(cls, mesh: trimesh.Trimesh, bvh: fcl.BVHModel, T: np.ndarray | None = None) -> Obstacle:
        return cls(mesh, bvh, np.eye(4) if T is None else T)

    def target(self) -> fcl.CollisionObject:
        T = self.T_frame_mesh
        return fcl.CollisionObject(self.bvh, fcl.Transform(T[:3, :3], T[:3, 3]))

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool whether ``points`` (N, 3), frame of the grasps, lie inside the mesh."""
        T = self.T_frame_mesh
        if np.array_equal(T, np.eye(4)):
            return self.mesh.contains(points)
        return self.mesh.contains((points - T[:3, 3]) @ T[:3, :3])


def mesh_bvh(mesh: trimesh.Trimesh) -> fcl.BVHModel:
    """The python-fcl BVH of ``mesh``'s triangles, its own frame (plain arrays: python-fcl
    reads them row by row, and trimesh's tracked arrays make each row a costly view)."""
    bvh = fcl.BVHModel()
    bvh.beginModel(len(mesh.vertices), len(mesh.faces))
    bvh.addSubModel(np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64))
    bvh.endModel()
    return bvh


def obstacle_collisions(
    obstacles: list[Obstacle],
    frames: np.ndarray,
    gripper: GripperConfig,
    where: np.ndarray | None = None,
) -> np.ndarray:
    """Whether the box model's gripper, swept along its approach, meets any of ``obstacles``
    at grasp ``frames`` (G, H, 4, 4): (G, H) bool, only where ``where`` (G, H) bool is set.

    Each swept box is tested against the obstacles' triangles with python-fcl, box against
    triangles (the box is solid, so an obstacle wholly inside it collides); a box wholly
    inside an obstacle meets no triangle, so box centres are also tested for containment.
    """
    # (B, 2, 3) grasp frame, grown by the clearance the labels ask for
    boxes = gripper_boxes(gripper, gripper.approach_distance, gripper.clearance)
    extents = boxes[:, 1] - boxes[:, 0]
    local_centres = boxes.mean(axis=1)
    rotation = frames[..., :3, :3]  # (G, H, 3, 3)
    centres = frames[..., None, :3, 3] + np.einsum("ghij,bj->ghbi", rotation, local_centres)
    blocked = np.zeros(centres.shape[:2], dtype=bool)
    if blocked.size == 0:
        return blocked
    targets = [o.target() for o in obstacles]
    request = fcl.CollisionRequest()
    probes = [fcl.CollisionObject(fcl.Box(*e), fcl.Transform()) for e in extents]
    # one box that meets the object settles the orientation: the palm's sweep (box 2)
    # meets it most often, so it goes first (about 1.4 boxes an orientation, not 3)
    order = [len(probes) - 1, *range(len(probes) - 1)]
    tested = np.ones(blocked.shape, dtype=bool) if where is None else np.asarray(where, bool)
    if tested.shape != blocked.shape:
        raise ValueError(f"where: shape {tested.shape}, not the frames' {blocked.shape}")
    for g, h in zip(*np.nonzero(tested), strict=True):  # the narrow phase runs in C++
        for b in order:
            probes[b].setTransform(fcl.Transform(rotation[g, h], centres[g, h, b]))
            if any(fcl.collide(probes[b], t, request, fcl.CollisionResult()) for t in targets):
                blocked[g, h] = True
                break
    # a box wholly inside an obstacle meets no triangle: its centre is then inside the mesh
    open_ = tested & ~blocked
    if open_.any():
        points = centres[open_].reshape(-1, 3)
        inside = np.zeros(len(points), dtype=bool)
        for o in obstacles:
            inside |= o.contains(points)
        blocked[open_] = inside.reshape(-1, centres.shape[2]).any(axis=-1)
    return blocked


def table_collisions(
    frames: np.ndarray,
    T_world_object: np.ndarray,
    gripper: GripperConfig,
    table_z: float,
    swept: SweptHand | None = None,
) -> np.ndarray:
    """Whether the swept gripper reaches below the table top: (P, G, H) bool.

    frames : (G, H, 4, 4) T_object_grasp; T_world_object : (P, 4, 4). Closed form: the lowest
    corner of the swept boxes (or of ``swept``'s hulls) against ``z = table_z``.
    """
    if swept is not None:
        return plane_collisions(frames, T_world_object, swept, table_z)
    swept = gripper_boxes(gripper, gripper.approach_distance, gripper.clearance)
    corners = box_corners(swept).reshape(-1, 3)
    # world z of a grasp-frame point p: row 2 of T_world_object @ T_object_grasp
    row = np.einsum("pj,ghjk->pghk", T_world_object[:, 2, :], frames)  # (P, G, H, 4)
    lowest = (row[..., None, :3] @ corners.T)[..., 0, :].min(axis=-1) + row[..., 3]
    return lowest < table_z


def free_regions(free: np.ndarray, step_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Circular runs of collision-free orientations and their median angles.

    free : (..., H) bool. Returns ``medians (..., H // 2) float64`` in [0, 360) degrees,
    NaN-padded and in order of their first orientation; ``counts (...) int16``; and
    ``full (...) bool`` (every orientation free: one region with no median, its slot NaN).
    A run that wraps past 360° is one region; its median is taken along the run.
    """
    h = free.shape[-1]
    lead = free.shape[:-1]
    flat = free.reshape(-1, h)
    starts = flat & ~np.roll(flat, 1, axis=-1)  # free here, occupied just before
    # run length from each index: distance to the next occupied index on the doubled circle
    doubled = np.concatenate([flat, flat, np.zeros((len(flat), 1), dtype=bool)], axis=-1)
    index = np.arange(2 * h + 1)
    blocked = np.where(~doubled, index, 2 * h + 1)
    next_blocked = np.minimum.accumulate(blocked[:, ::-1], axis=-1)[:, ::-1][:, :h]
    length = next_blocked - index[:h]
    median = np.mod((index[:h] + (length - 1) / 2.0) * step_deg, 360.0)
    medians = np.full((len(flat), h // 2), np.nan)
    row, col = np.nonzero(starts)
    slot = np.cumsum(starts, axis=-1)[row, col] - 1
    medians[row, slot] = median[row, col]
    counts = starts.sum(axis=-1)
    full = flat.all(axis=-1)
    counts = np.where(full, 1, counts).astype(np.int16)
    return medians.reshape(*lead, h // 2), counts.reshape(lead), full.reshape(lead)
