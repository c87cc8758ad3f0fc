"""Sparse label rows of one view (SPEC §7, §7a, §9): visible contacts, orientations, one grasp
a pixel, over every object the view shows."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial.transform import Rotation

from gpnet_datagen.render.cameras import Camera, project
from gpnet_datagen.schemas.config import RenderConfig
from gpnet_datagen.schemas.records import GraspTable, ObjectAnnotation
from gpnet_datagen.schemas.views import LabelRows
from gpnet_datagen.workers.frames import cross
from gpnet_datagen.workers.grasps.hinge import approach_directions, free_regions, reference_approach


@dataclass(frozen=True)
class PlacedGrasps:
    """One object's grasps where a view finds them: its pose and, per grasp, the hinge
    results there (a stable pose's for a single object, the scene's for a scene).

    T_world_object : (4, 4); free : (G, H) bool collision-free orientations;
    positive : (G,) bool q; index : the object's instance in the view (1 for a lone object).
    """

    grasps: GraspTable
    T_world_object: np.ndarray
    free: np.ndarray
    positive: np.ndarray
    step_deg: float
    index: int = 1

    @cached_property
    def approaches(self) -> ApproachTable:
        """The view-independent part of the approach choice, computed once."""
        return ApproachTable.of(self)

    @classmethod
    def in_pose(cls, record: ObjectAnnotation, pose_index: int) -> PlacedGrasps:
        """A single object in its stable pose ``pose_index``."""
        hinge = record.hinge
        return cls(
            grasps=record.grasps,
            T_world_object=record.stable_poses.transforms[pose_index],
            free=hinge.free[pose_index],
            positive=hinge.positive[pose_index],
            step_deg=hinge.step_deg,
        )


def project_labels(
    record: ObjectAnnotation,
    pose_index: int,
    camera: Camera,
    depth: np.ndarray,
    mask: np.ndarray,
    config: RenderConfig,
) -> tuple[LabelRows, int]:
    """The label rows of a view of ``record`` in stable pose ``pose_index``, and how many
    contacts the depth rule dropped (see :func:`scene_labels`); mask : (H, W) bool."""
    placed = PlacedGrasps.in_pose(record, pose_index)
    return scene_labels([placed], camera, depth, mask.astype(np.uint16), config)


def scene_labels(
    objects: list[PlacedGrasps],
    camera: Camera,
    depth: np.ndarray,
    instance: np.ndarray,
    config: RenderConfig,
) -> tuple[LabelRows, int]:
    """The label rows of one view over every object in it, and how many contacts the depth
    rule dropped.

    depth : (H, W) float32, instance : (H, W) uint16 the rendered view. A contact is visible
    when it projects into the image onto a pixel that shows its own object (another object in
    front hides it) and the rendered depth there matches its own depth within
    ``config.visibility_tolerance`` either way (SPEC §7a: GP-net reads the contact back from
    the depth at its pixel, so a pixel that shows a surface behind the contact, on a rim or a
    depth edge, cannot carry it); of two visible contacts the one whose depth matches best
    anchors the row. One row per pixel: the highest ε × collision-free, then the lowest
    (object, grasp). The count is of contacts on their object's pixels that the rule drops
    because the pixel shows a surface behind them.
    """
    parts = [_candidates(o, camera, depth, instance, config) for o in objects]
    behind = sum(p.pop("behind") for p in parts)
    # a lone object's candidates as they are: every column is gathered into fresh rows below
    cat = (
        parts[0]
        if len(parts) == 1
        else {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    )
    key = cat["uv"][:, 1].astype(np.int64) * camera.width + cat["uv"][:, 0]
    order = np.lexsort((cat["grasp_id"], cat["object_index"], -cat["score"], key))
    first = np.ones(len(order), dtype=bool)
    first[1:] = key[order][1:] != key[order][:-1]
    keep = order[first]
    fields = {k: v[keep] for k, v in cat.items() if k != "score"}
    for column in fields.values():  # fresh arrays of this call: the record holds them as they are
        column.flags.writeable = False
    return LabelRows(**fields), int(behind)


def _candidates(
    placed: PlacedGrasps,
    camera: Camera,
    depth: np.ndarray,
    instance: np.ndarray,
    config: RenderConfig,
) -> dict:
    """Every visible grasp of one object as candidate rows (with their ``score``), and the
    count of contacts the depth rule drops (``behind``)."""
    grasps = placed.grasps
    T_camera_object = camera.T_camera_world @ placed.T_world_object
    contacts = grasps.contacts @ T_camera_object[:3, :3].T + T_camera_object[:3, 3]  # (G, 2, 3)
    uv = project(contacts.reshape(-1, 3), camera.intrinsics).reshape(-1, 2, 2)
    pixel = np.round(uv).astype(np.int64)
    z = contacts[..., 2]
    unsigned = pixel.view(np.uint64)  # a negative coordinate wraps past the image's size
    inside = (z > 0) & (unsigned[..., 0] < camera.width) & (unsigned[..., 1] < camera.height)
    at = np.where(inside[..., None], pixel, 0)  # (G, 2, 2) pixels, (0, 0) for those outside
    rendered = depth[at[..., 1], at[..., 0]]
    on_object = inside & (instance[at[..., 1], at[..., 0]] == placed.index)
    tolerance = config.visibility_tolerance
    error = np.abs(rendered - z)
    visible = on_object & (error <= tolerance)
    behind = int(np.count_nonzero(on_object & (rendered > z + tolerance)))
    mismatch = np.where(visible, error, np.inf)
    anchor = np.argmin(mismatch, axis=1)  # (G,) 0 or 1
    ids = np.flatnonzero(visible.any(axis=1))
    anchor = anchor[ids]

    approach = _approaches(placed, camera, ids)  # (n, 3) object frame
    x = grasps.axes[ids] * np.where(anchor == 0, 1.0, -1.0)[:, None]
    y = cross(approach, x)
    R_object_grasp = np.stack([x, y, approach], axis=-1)
    R_camera_grasp = T_camera_object[:3, :3] @ R_object_grasp
    # orthonormal by construction: no estimate of the nearest rotation (the same quaternions)
    quaternion = Rotation.from_matrix(R_camera_grasp, assume_valid=True).as_quat()[:, [3, 0, 1, 2]]
    quaternion *= np.where(quaternion[:, :1] < 0, -1.0, 1.0)

    collision_free = ~placed.approaches.blocked[ids]
    centre = grasps.centres[ids] @ T_camera_object[:3, :3].T + T_camera_object[:3, 3]
    return {
        "uv": pixel[ids, anchor],
        "q": placed.positive[ids].astype(np.uint8),
        "epsilon": grasps.epsilon[ids],
        "collision_free": collision_free,
        "quaternion": quaternion.reshape(-1, 4),
        "width": grasps.widths[ids],
        "contact_depth": z[ids, anchor],
        "grasp_id": ids,
        "object_index": np.full(len(ids), placed.index, dtype=np.int32),
        "tcp_uv": project(centre, camera.intrinsics) if len(ids) else np.zeros((0, 2)),
        "tcp_depth": centre[:, 2],
        "score": grasps.epsilon[ids] * collision_free,
        "behind": behind,
    }


def _approaches(placed: PlacedGrasps, camera: Camera, ids: np.ndarray) -> np.ndarray:
    """Per grasp the collision-free approach (n, 3), object frame, most aligned with the
    camera's principal ray: among region medians, or among all orientations when the whole
    circle is free. Without a free orientation: the approach closest to straight down onto
    the support (the authors' fallback for negatives)."""
    table = placed.approaches
    ray = placed.T_world_object[:3, :3].T @ camera.T_world_camera[:3, 2]  # object frame
    directions = table.directions[ids]
    alignment = np.where(table.candidate[ids], directions @ ray, -np.inf)
    best = directions[np.arange(len(ids)), np.argmax(alignment, axis=1)]
    return np.where(table.blocked[ids, None], table.down[ids], best)


@dataclass(frozen=True)
class ApproachTable:
    """The approaches a view chooses among, per grasp of one placed object (the same for
    every view of it). directions : (G, K, 3) object frame; candidate : (G, K) bool, the
    region medians (or every orientation when the whole circle is free); blocked : (G,) no
    free orientation; down : (G, 3) the fallback approach closest to straight down."""

    directions: np.ndarray
    candidate: np.ndarray
    blocked: np.ndarray
    down: np.ndarray

    @classmethod
    def of(cls, placed: PlacedGrasps) -> ApproachTable:
        free, axes = placed.free, placed.grasps.axes
        R_world_object = placed.T_world_object[:3, :3]
        steps = free.shape[-1]
        medians_deg, _, full = free_regions(free, placed.step_deg)
        medians = np.radians(medians_deg)  # (G, R), NaN padded
        every = np.broadcast_to(np.arange(steps) * (2 * np.pi / steps), (len(axes), steps))
        width = max(medians.shape[1], steps)
        candidates = np.full((len(axes), width), np.nan)
        candidates[:, : medians.shape[1]] = medians
        candidates[full, :steps] = every[full]
        return cls(
            directions=approach_directions(axes, np.nan_to_num(candidates)),
            candidate=~np.isnan(candidates),
            blocked=~free.any(axis=-1),
            down=reference_approach(axes @ R_world_object.T) @ R_world_object,  # world -z
        )
