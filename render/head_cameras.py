"""Robot-head cameras in front of a furniture unit (SPEC §10 Cameras).

Where the head stands is geometry and lives in ``workers.scenes.furniture.head_view``; this module
turns it into a ``Camera``: a no-roll pose and intrinsics jittered as ``sample_camera`` does.
"""

from __future__ import annotations

import numpy as np

from gpnet_datagen.render.cameras import Camera, look_at_pose
from gpnet_datagen.schemas.config import CameraConfig, FurnitureConfig
from gpnet_datagen.workers.scenes.furniture import Unit, head_view


def head_camera(
    unit: Unit,
    config: FurnitureConfig,
    cameras: CameraConfig,
    lookat_offset: float,
    rng: np.random.Generator,
) -> Camera:
    """One head camera for ``unit``: ``head_view``'s position and target, the image x-axis
    horizontal, intrinsics drawn from ``cameras``. Raises ``SceneError`` (a ValueError) when no
    head position of ``config.camera_tries`` draws sees the region centre."""
    view = head_view(unit, config, cameras, lookat_offset, rng)
    focal = rng.uniform(cameras.focal_min, cameras.focal_max)
    intrinsics = np.array(
        [
            [focal, 0.0, rng.uniform(cameras.cx_min, cameras.cx_max)],
            [0.0, focal, rng.uniform(cameras.cy_min, cameras.cy_max)],
            [0.0, 0.0, 1.0],
        ]
    )
    pose = look_at_pose(view.position, view.target, view.azimuth)
    return Camera(intrinsics, pose, cameras.width, cameras.height)
