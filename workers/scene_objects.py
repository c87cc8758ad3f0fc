"""What composing a scene needs of one annotated object, and where its points are at a pose.

Object frame as :mod:`workers.collision`: origin at the centre of mass; the object's exact
convex pieces are its body in every scene stage (placement, settle, contacts).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from gpnet_datagen.workers.physics import piece_hulls


@dataclass(frozen=True)
class SceneObject:
    """What composing a scene needs of one annotated object.

    pieces : list of (n_c, 3) float64 convex piece vertices, object frame (origin = centre of
    mass). stable_poses : (P, 4, 4) float64 T_world_object resting on the table at world
    x = y = 0. probabilities : (P,) float64, most probable first. volume : m³.
    """

    object_id: str
    pieces: list[np.ndarray]
    stable_poses: np.ndarray
    probabilities: np.ndarray
    volume: float

    @cached_property
    def hulls(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Each piece's convex hull (:func:`workers.physics.piece_hulls`), made once."""
        return piece_hulls(self.pieces)


def top_z(obj: SceneObject, T: np.ndarray) -> float:
    """World z of the object's highest point at T_world_object (4, 4)."""
    return max(float((piece @ T[2, :3]).max()) for piece in obj.pieces) + float(T[2, 3])


def radius(obj: SceneObject) -> float:
    """Radius of the object's bounding sphere about its centre of mass, m."""
    return max(float(np.linalg.norm(piece, axis=1).max()) for piece in obj.pieces)


def radii(objects: list[SceneObject]) -> np.ndarray:
    """(K,) radius, m, of each object's bounding sphere about its centre of mass."""
    return np.array([max(np.linalg.norm(c, axis=1).max() for c in o.pieces) for o in objects])


def sphere_gaps(objects: list[SceneObject], T_world_object: np.ndarray) -> np.ndarray:
    """(K, K) float64 gap between the objects' bounding spheres about their centres of mass at
    T_world_object (K, 4, 4), m: a lower bound on their distance."""
    centres = T_world_object[:, :3, 3]
    r = radii(objects)
    return np.linalg.norm(centres[:, None] - centres[None], axis=2) - r[:, None] - r
