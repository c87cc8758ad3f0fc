"""The parallel gripper as axis-aligned boxes in the grasp frame (SPEC §5)."""

from __future__ import annotations

import numpy as np

from gpnet_datagen.schemas.config import GripperConfig


def gripper_boxes(config: GripperConfig, sweep: float = 0.0, margin: float = 0.0) -> np.ndarray:
    """Finger and palm boxes of the open gripper, lengthened by ``sweep`` along -z and grown
    by ``margin`` on every side.

    A box translated along its own z-axis sweeps exactly a longer box, so ``sweep =
    config.approach_distance`` gives the whole approach as three boxes. A box grown by
    ``margin`` holds every point within ``margin`` of the box (and a little more at its
    edges and corners), so testing it is a conservative clearance test.
    Returns (3, 2, 3) float64: per box (left finger, right finger, palm) its min and max
    corner in the grasp frame (x closing, z approach, origin at the grasp centre), metres.
    """
    fx, fy, fz = config.finger_size
    px, py, pz = config.palm_size
    tip = config.fingertip_depth
    inner = 0.5 * config.opening
    base = tip - fz
    boxes = np.array(
        [
            [[-inner - fx, -fy / 2, base - sweep], [-inner, fy / 2, tip]],
            [[inner, -fy / 2, base - sweep], [inner + fx, fy / 2, tip]],
            [[-px / 2, -py / 2, base - pz - sweep], [px / 2, py / 2, base]],
        ]
    )
    boxes[:, 0] -= margin
    boxes[:, 1] += margin
    return boxes


def box_corners(boxes: np.ndarray) -> np.ndarray:
    """The 8 corners (B, 8, 3) of boxes given as (B, 2, 3) min/max corners."""
    bits = np.array([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)])
    return np.where(bits[None].astype(bool), boxes[:, None, 1], boxes[:, None, 0])


def wrist_box(
    config: GripperConfig, size: tuple[float, float, float], sweep: float = 0.0
) -> np.ndarray:
    """The wrist proxy (SPEC §10): a box of ``size`` (x, y, z) right behind the palm along -z,
    lengthened by ``sweep`` along -z as :func:`gripper_boxes`. Returns (1, 2, 3) float64 min
    and max corners in the grasp frame, grown by ``config.clearance`` as the gripper is."""
    base = config.fingertip_depth - config.finger_size[2] - config.palm_size[2]
    wx, wy, wz = size
    box = np.array([[[-wx / 2, -wy / 2, base - wz - sweep], [wx / 2, wy / 2, base]]])
    box[:, 0] -= config.clearance
    box[:, 1] += config.clearance
    return box
