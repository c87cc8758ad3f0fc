"""What a view shows: the prepared object in one stable pose on the table."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh


@dataclass(frozen=True)
class Scene:
    """mesh : object frame; T_world_object : (4, 4); table top at ``table_z``, extent
    ``table_size`` (x, y) metres centred on the world origin."""

    mesh: trimesh.Trimesh
    T_world_object: np.ndarray
    table_z: float
    table_size: tuple[float, float]
