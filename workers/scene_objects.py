"""What composing a scene needs of one annotated object, and where its points are at a pose.

Object frame as :mod:`workers.collision`: origin at the centre of mass; the object's exact
convex pieces are its body in every scene stage (placement, settle, contacts).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import fcl
import numpy as np

from gpnet_datagen.workers.physics import piece_hulls, pieces_obj_text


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

    @cached_property
    def radius(self) -> float:
        """Radius of the bounding sphere about the centre of mass, m (every placement try
        asks it of every object placed)."""
        return max(float(np.linalg.norm(piece, axis=1).max()) for piece in self.pieces)

    @cached_property
    def pieces_text(self) -> str:
        """The OBJ text of the hulls that pybullet reads as the object's compound shape
        (:func:`workers.physics.pieces_obj_text`), made once for every scene it settles in."""
        return pieces_obj_text(self.hulls)

    @cached_property
    def convexes(self) -> list[fcl.Convex]:
        """Each piece's hull as a python-fcl convex, made once (every composing stage poses
        its own collision objects of these shapes)."""
        shapes = []
        for vertices, triangles in self.hulls:
            faces = np.column_stack([np.full(len(triangles), 3), triangles]).ravel()
            shapes.append(fcl.Convex(vertices, len(triangles), faces))
        return shapes

    @cached_property
    def piece_spheres(self) -> tuple[np.ndarray, np.ndarray]:
        """A bounding sphere of each piece: centres (C, 3) object frame (the mean of its
        vertices) and radii (C,), m."""
        centres = np.array([piece.mean(axis=0) for piece in self.pieces]).reshape(-1, 3)
        radii = np.array(
            [np.linalg.norm(p - c, axis=1).max() for p, c in zip(self.pieces, centres, strict=True)]
        )
        return centres, radii


def top_z(obj: SceneObject, T: np.ndarray) -> float:
    """World z of the object's highest point at T_world_object (4, 4)."""
    return max(float((piece @ T[2, :3]).max()) for piece in obj.pieces) + float(T[2, 3])


def radius(obj: SceneObject) -> float:
    """Radius of the object's bounding sphere about its centre of mass, m."""
    return obj.radius


def radii(objects: list[SceneObject]) -> np.ndarray:
    """(K,) radius, m, of each object's bounding sphere about its centre of mass."""
    return np.array([o.radius for o in objects])


def sphere_gaps(objects: list[SceneObject], T_world_object: np.ndarray) -> np.ndarray:
    """(K, K) float64 gap between the objects' bounding spheres about their centres of mass at
    T_world_object (K, 4, 4), m: a lower bound on their distance."""
    centres = T_world_object[:, :3, 3]
    r = radii(objects)
    return np.linalg.norm(centres[:, None] - centres[None], axis=2) - r[:, None] - r
