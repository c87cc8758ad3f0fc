"""Sparse label rows of one view (SPEC §7, §7a): visible contacts, orientations, one grasp a
pixel."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from gpnet_datagen.render.cameras import Camera, project
from gpnet_datagen.schemas.config import RenderConfig
from gpnet_datagen.schemas.records import ObjectAnnotation
from gpnet_datagen.schemas.views import LabelRows
from gpnet_datagen.workers.hinge import approach_directions, reference_approach


def project_labels(
    record: ObjectAnnotation,
    pose_index: int,
    camera: Camera,
    depth: np.ndarray,
    mask: np.ndarray,
    config: RenderConfig,
) -> tuple[LabelRows, int]:
    """The label rows of a view of ``record`` in stable pose ``pose_index``, and how many
    contacts the depth rule dropped.

    depth, mask : (H, W) the rendered view. A contact is visible when it projects into the
    image onto the object's mask and the rendered depth there matches its own depth within
    ``config.visibility_tolerance`` either way (SPEC §7a: GP-net reads the contact back from
    the depth at its pixel, so a pixel that shows a surface behind the contact, on a rim or a
    depth edge, cannot carry it); of two visible contacts the one whose depth matches the
    rendering best anchors the row. The count is of contacts on the mask and not hidden that
    the rule drops because the pixel shows a surface behind them.
    """
    grasps, hinge = record.grasps, record.hinge
    T_world_object = record.stable_poses.transforms[pose_index]
    T_camera_object = camera.T_camera_world @ T_world_object
    contacts = grasps.contacts @ T_camera_object[:3, :3].T + T_camera_object[:3, 3]  # (G, 2, 3)
    uv = project(contacts.reshape(-1, 3), camera.intrinsics).reshape(-1, 2, 2)
    pixel = np.round(uv).astype(np.int64)
    z = contacts[..., 2]
    inside = (
        (z > 0)
        & (pixel[..., 0] >= 0)
        & (pixel[..., 0] < camera.width)
        & (pixel[..., 1] >= 0)
        & (pixel[..., 1] < camera.height)
    )
    row, col = np.where(inside, pixel[..., 1], 0), np.where(inside, pixel[..., 0], 0)
    rendered = depth[row, col]
    on_object = inside & mask[row, col]
    tolerance = config.visibility_tolerance
    visible = on_object & (np.abs(rendered - z) <= tolerance)
    behind = int(np.count_nonzero(on_object & (rendered > z + tolerance)))
    mismatch = np.where(visible, np.abs(rendered - z), np.inf)
    anchor = np.argmin(mismatch, axis=1)  # (G,) 0 or 1
    ids = np.flatnonzero(visible.any(axis=1))
    anchor = anchor[ids]

    approach = _approaches(record, pose_index, camera, ids)  # (n, 3) object frame
    x = grasps.axes[ids] * np.where(anchor == 0, 1.0, -1.0)[:, None]
    y = np.cross(approach, x)
    R_object_grasp = np.stack([x, y, approach], axis=-1)
    R_camera_grasp = T_camera_object[:3, :3] @ R_object_grasp
    quaternion = Rotation.from_matrix(R_camera_grasp).as_quat()[:, [3, 0, 1, 2]]
    quaternion *= np.where(quaternion[:, :1] < 0, -1.0, 1.0)

    score = grasps.epsilon[ids] * hinge.collision_free[pose_index, ids]
    uv_pixel = pixel[ids, anchor]
    key = uv_pixel[:, 1] * camera.width + uv_pixel[:, 0]
    order = np.lexsort((ids, -score, key))  # per pixel: best score, then lowest grasp id
    first = np.ones(len(order), dtype=bool)
    first[1:] = key[order][1:] != key[order][:-1]
    keep = order[first]

    g = ids[keep]
    centre = grasps.centres[g] @ T_camera_object[:3, :3].T + T_camera_object[:3, 3]
    rows = LabelRows(
        uv=uv_pixel[keep],
        q=hinge.positive[pose_index, g].astype(np.uint8),
        epsilon=grasps.epsilon[g],
        collision_free=hinge.collision_free[pose_index, g],
        quaternion=quaternion[keep],
        width=grasps.widths[g],
        contact_depth=z[g, anchor[keep]],
        grasp_id=g,
        tcp_uv=project(centre, camera.intrinsics) if len(g) else np.zeros((0, 2)),
        tcp_depth=centre[:, 2],
    )
    return rows, behind


def _approaches(
    record: ObjectAnnotation, pose_index: int, camera: Camera, ids: np.ndarray
) -> np.ndarray:
    """Per grasp the collision-free approach (n, 3), object frame, most aligned with the
    camera's principal ray: among region medians, or among all orientations when the whole
    circle is free. Without a free orientation: the approach closest to straight down onto
    the table (the authors' fallback for negatives)."""
    hinge = record.hinge
    axes = record.grasps.axes[ids]
    R_world_object = record.stable_poses.transforms[pose_index, :3, :3]
    ray = R_world_object.T @ camera.T_world_camera[:3, 2]  # principal ray, object frame
    steps = hinge.free.shape[-1]
    medians = np.radians(hinge.region_medians_deg[pose_index, ids])  # (n, R), NaN padded
    every = np.broadcast_to(np.arange(steps) * (2 * np.pi / steps), (len(ids), steps))
    full = hinge.full_circle[pose_index, ids]
    width = max(medians.shape[1], steps)
    candidates = np.full((len(ids), width), np.nan)
    candidates[:, : medians.shape[1]] = medians
    candidates[full, :steps] = every[full]
    directions = approach_directions(axes, np.nan_to_num(candidates))
    alignment = np.where(np.isnan(candidates), -np.inf, directions @ ray)
    best = directions[np.arange(len(ids)), np.argmax(alignment, axis=1)]
    down = reference_approach(axes @ R_world_object.T) @ R_world_object  # world -z, object
    blocked = ~hinge.collision_free[pose_index, ids]
    return np.where(blocked[:, None], down, best)
