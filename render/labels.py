"""Sparse label rows of one view (SPEC §7, §7a, §9): visible contacts, orientations, one grasp
a pixel, over every object the view shows."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial.transform import Rotation

from gpnet_datagen.render.cameras import Camera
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
    rule dropped: :func:`views_labels` of a batch of one."""
    ((rows, behind),) = views_labels(objects, [camera], [depth], [instance], config)
    return rows, behind


def views_labels(
    objects: list[PlacedGrasps],
    cameras: list[Camera],
    depths: list[np.ndarray],
    instances: list[np.ndarray],
    config: RenderConfig,
) -> list[tuple[LabelRows, int]]:
    """Per view, the label rows over every object in it and how many contacts the depth rule
    dropped; the views of one batch (V cameras, their depths (H, W) float32 and instances
    (H, W) uint16 as rendered) are worked together, each view's rows its own.

    A contact is visible when it projects into the image onto a pixel that shows its own
    object (another object in front hides it) and the rendered depth there matches its own
    depth within ``config.visibility_tolerance`` either way (SPEC §7a: GP-net reads the
    contact back from the depth at its pixel, so a pixel that shows a surface behind the
    contact, on a rim or a depth edge, cannot carry it); of two visible contacts the one
    whose depth matches best anchors the row. One row per pixel: the highest ε ×
    collision-free, then the lowest (object, grasp). The count is of contacts on their
    object's pixels that the rule drops because the pixel shows a surface behind them.
    """
    T_camera_world = np.stack([c.T_camera_world for c in cameras])
    parts = [_candidates(o, cameras, T_camera_world, depths, instances, config) for o in objects]
    behind = np.sum([p.pop("behind") for p in parts], axis=0)  # (V,)
    # a lone object's candidates as they are: every column is gathered into fresh rows below
    cat = (
        parts[0]
        if len(parts) == 1
        else {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    )
    view = cat.pop("view")
    width = np.array([c.width for c in cameras], dtype=np.int64)[view]
    key = cat["uv"][:, 1].astype(np.int64) * width + cat["uv"][:, 0]
    order = np.lexsort((cat["grasp_id"], cat["object_index"], -cat["score"], key, view))
    first = np.ones(len(order), dtype=bool)
    first[1:] = (key[order][1:] != key[order][:-1]) | (view[order][1:] != view[order][:-1])
    keep = order[first]
    fields = {k: v[keep] for k, v in cat.items() if k != "score"}
    ends = np.searchsorted(view[keep], np.arange(len(cameras) + 1))
    out = []
    for v in range(len(cameras)):
        # a view's rows are slices of the batch's fresh columns (check_array copies those
        # already of their stored type; it converts the rest into arrays of their own)
        rows = {k: c[ends[v] : ends[v + 1]] for k, c in fields.items()}
        out.append((LabelRows(**rows), int(behind[v])))
    return out


def _candidates(
    placed: PlacedGrasps,
    cameras: list[Camera],
    T_camera_world: np.ndarray,
    depths: list[np.ndarray],
    instances: list[np.ndarray],
    config: RenderConfig,
) -> dict:
    """Every visible grasp of one object in each of V views as candidate rows (with their
    ``view`` and ``score``), and per view the count of contacts the depth rule drops
    (``behind``, (V,)). ``T_camera_world`` (V, 4, 4), the cameras' own."""
    grasps = placed.grasps
    T_camera_object = T_camera_world @ placed.T_world_object  # (V, 4, 4)
    R, t = T_camera_object[:, :3, :3], T_camera_object[:, :3, 3]
    # each view's product the same as alone (a stack of the same small products)
    contacts = grasps.contacts @ R.transpose(0, 2, 1)[:, None] + t[:, None, None]  # (V, G, 2, 3)
    K = np.stack([c.intrinsics for c in cameras])
    uvw = contacts.reshape(len(cameras), -1, 3) @ K.transpose(0, 2, 1)
    uv = (uvw[..., :2] / uvw[..., 2:3]).reshape(*contacts.shape[:-1], 2)  # (V, G, 2, 2)
    pixel = np.round(uv).astype(np.int64)
    z = contacts[..., 2]
    unsigned = pixel.view(np.uint64)  # a negative coordinate wraps past the image's size
    w = np.array([c.width for c in cameras], dtype=np.uint64)[:, None, None]
    h = np.array([c.height for c in cameras], dtype=np.uint64)[:, None, None]
    inside = (z > 0) & (unsigned[..., 0] < w) & (unsigned[..., 1] < h)
    at = np.where(inside[..., None], pixel, 0)  # (V, G, 2, 2) pixels, (0, 0) for those outside
    rendered = np.stack([d[a[..., 1], a[..., 0]] for d, a in zip(depths, at, strict=True)])
    shown = np.stack([i[a[..., 1], a[..., 0]] for i, a in zip(instances, at, strict=True)])
    on_object = inside & (shown == placed.index)
    tolerance = config.visibility_tolerance
    error = np.abs(rendered - z)
    visible = on_object & (error <= tolerance)
    behind = np.count_nonzero(on_object & (rendered > z + tolerance), axis=(1, 2))
    mismatch = np.where(visible, error, np.inf)
    view, ids = np.nonzero(visible.any(axis=2))  # by view, then grasp
    anchor = np.argmin(mismatch[view, ids], axis=1)  # (n,) 0 or 1

    rays = np.stack([placed.T_world_object[:3, :3].T @ c.T_world_camera[:3, 2] for c in cameras])
    approach = _approaches(placed, rays[view], ids)  # (n, 3) object frame
    x = grasps.axes[ids] * np.where(anchor == 0, 1.0, -1.0)[:, None]
    y = cross(approach, x)
    R_object_grasp = np.stack([x, y, approach], axis=-1)
    R_camera_grasp = R[view] @ R_object_grasp
    # orthonormal by construction: no estimate of the nearest rotation (the same quaternions)
    quaternion = Rotation.from_matrix(R_camera_grasp, assume_valid=True).as_quat()[:, [3, 0, 1, 2]]
    quaternion *= np.where(quaternion[:, :1] < 0, -1.0, 1.0)

    collision_free = ~placed.approaches.blocked[ids]
    centre = (grasps.centres[ids][:, None] @ R[view].transpose(0, 2, 1))[:, 0] + t[view]
    tcp = centre[:, None] @ K[view].transpose(0, 2, 1)
    return {
        "uv": pixel[view, ids, anchor],
        "q": placed.positive[ids].astype(np.uint8),
        "epsilon": grasps.epsilon[ids],
        "collision_free": collision_free,
        "quaternion": quaternion.reshape(-1, 4),
        "width": grasps.widths[ids],
        "contact_depth": z[view, ids, anchor],
        "grasp_id": ids,
        "object_index": np.full(len(ids), placed.index, dtype=np.int32),
        "tcp_uv": tcp[:, 0, :2] / tcp[:, 0, 2:3],
        "tcp_depth": centre[:, 2],
        "score": grasps.epsilon[ids] * collision_free,
        "view": view,
        "behind": behind,
    }


def view_approaches(placed: PlacedGrasps, camera: Camera, ids: np.ndarray) -> np.ndarray:
    """Per grasp ``ids`` (n,) the approach (n, 3), object frame, that a label row of it in
    ``camera``'s view takes (the rule of :func:`views_labels`): for a reader, such as the
    export, that orients grasps of one stored view."""
    ray = placed.T_world_object[:3, :3].T @ camera.T_world_camera[:3, 2]  # object frame
    return _approaches(placed, np.broadcast_to(ray, (len(ids), 3)), ids)


def _approaches(placed: PlacedGrasps, rays: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """Per grasp ``ids`` (n,) the collision-free approach (n, 3), object frame, most aligned
    with its view's principal ray ``rays`` (n, 3), object frame: among region medians, or
    among all orientations when the whole circle is free. Without a free orientation: the
    approach closest to straight down onto the support (the authors' fallback for
    negatives)."""
    table = placed.approaches
    directions = table.directions[ids]
    alignment = np.where(table.candidate[ids], (directions @ rays[:, :, None])[..., 0], -np.inf)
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
