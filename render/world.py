"""What a view renders: the meshes of a scene's objects over an infinite-looking floor."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh


@dataclass(frozen=True)
class RenderWorld:
    """mesh : placed by T_world_object (4, 4) (a lone object's mesh stays in its own frame,
    so that the rays move rather than its vertices); the floor plane at ``floor_z``, extent
    ``floor_size`` (x, y) metres centred on the world origin: the open table's top, or the room
    floor under a furniture unit (whose boxes are then part of ``mesh``).

    face_instance : (F,) uint16, the instance of each face of ``mesh`` (k for the scene's k-th
    object, 0 for a unit's boxes); None: every face is instance 1.
    """

    mesh: trimesh.Trimesh
    T_world_object: np.ndarray
    floor_z: float
    floor_size: tuple[float, float]
    face_instance: np.ndarray | None = None
