"""What a view shows: a mesh (one object, or every object of a scene) on the table."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh


@dataclass(frozen=True)
class Scene:
    """mesh : object frame; T_world_object : (4, 4); table top at ``table_z``, extent
    ``table_size`` (x, y) metres centred on the world origin.

    face_instance : (F,) uint16, the instance (1..K) of each face of ``mesh`` where it holds
    several objects (a scene's, in the world frame); None: every face is instance 1.
    """

    mesh: trimesh.Trimesh
    T_world_object: np.ndarray
    table_z: float
    table_size: tuple[float, float]
    face_instance: np.ndarray | None = None
