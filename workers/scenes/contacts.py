"""Contacts between a scene's objects and with its support, in python-fcl (SPEC §9).

World frame as SPEC §0, metres. Objects are their exact convex pieces
(:mod:`workers.grasps.collision`)
as python-fcl convexes; the support's boxes are ``(B, 2, 3)`` float64 min and max corners. A
pair whose bounding spheres (about the centres of mass) are apart is never tested.
"""

from __future__ import annotations

from dataclasses import dataclass

import fcl
import numpy as np

from gpnet_datagen.workers.scenes.scene_objects import SceneObject, radii, sphere_gaps


def fcl_pieces(obj: SceneObject, T: np.ndarray | None = None) -> list[fcl.CollisionObject]:
    """The object's convex pieces as python-fcl objects, at T_world_object (4, 4) if given."""
    pose = _transform(np.eye(4) if T is None else T)
    return [fcl.CollisionObject(convex, pose) for convex in obj.convexes]


@dataclass
class Placed:
    """An object placed in a scene: its pieces as python-fcl convexes at its pose, and their
    bounding spheres there (centres (C, 3) world, radii (C,), m)."""

    shapes: list[fcl.CollisionObject]
    centres: np.ndarray
    radii: np.ndarray


def placed(obj: SceneObject, shapes: list[fcl.CollisionObject], T: np.ndarray) -> Placed:
    """``obj``'s pieces ``shapes`` (:func:`fcl_pieces`) moved to T_world_object (4, 4)."""
    for shape in shapes:
        shape.setTransform(_transform(T))
    centres, radii = obj.piece_spheres
    return Placed(shapes, centres @ T[:3, :3].T + T[:3, 3], radii)


def clear_of(mover: Placed, others: list[Placed], clearance: float) -> bool:
    """Whether every piece of ``mover`` is at least ``clearance`` (m) from every piece of
    ``others`` by python-fcl's distance. Only the pairs whose bounding spheres are nearer
    than ``clearance`` are asked (a scan's tens of pieces make thousands of pairs, nearly
    all of them far apart), and the first pair nearer than it answers."""
    request = fcl.DistanceRequest()
    for other in others:
        gap = np.linalg.norm(mover.centres[:, None] - other.centres[None], axis=2)
        gap -= mover.radii[:, None] + other.radii[None]
        for a, b in zip(*np.nonzero(gap < clearance), strict=True):
            distance = fcl.distance(mover.shapes[a], other.shapes[b], request, fcl.DistanceResult())
            if distance < clearance:
                return False
    return True


def penetration_depths(objects: list[SceneObject], T_world_object: np.ndarray) -> np.ndarray:
    """(K, K) float64 largest interpenetration depth, metres, between each pair of objects at
    T_world_object (K, 4, 4): python-fcl contacts between their convex pieces; 0 on the
    diagonal and for separated pairs."""
    depth = np.zeros((len(objects), len(objects)))
    near = np.triu(sphere_gaps(objects, T_world_object) < 0.0, 1)
    shapes = [fcl_pieces(o, T) for o, T in zip(objects, T_world_object, strict=True)]
    for a, b in zip(*np.nonzero(near), strict=True):
        depth[a, b] = depth[b, a] = _deepest(shapes[a], shapes[b])
    return depth


def support_penetration(
    objects: list[SceneObject], T_world_object: np.ndarray, boxes: np.ndarray
) -> np.ndarray:
    """(K,) float64 largest interpenetration depth, metres, of each object at T_world_object
    (K, 4, 4) into the support's static boxes (B, 2, 3) world min/max corners (a unit's panel
    or board, the table): python-fcl contacts between its convex pieces and each box whose
    bounds its bounding sphere reaches; 0 where none."""
    depth = np.zeros(len(objects))
    if not len(boxes) or not objects:
        return depth
    low, high = boxes[:, 0], boxes[:, 1]
    centres = T_world_object[:, :3, 3]
    outside = np.maximum(
        np.maximum(low[None] - centres[:, None], 0.0), centres[:, None] - high[None]
    )
    # the bounding sphere's distance to each box (K, B): a lower bound on the object's
    gap = np.linalg.norm(outside, axis=2) - radii(objects)[:, None]
    solids = [
        fcl.CollisionObject(fcl.Box(*(b - a)), fcl.Transform(np.eye(3), (a + b) / 2.0))
        for a, b in zip(low, high, strict=True)
    ]
    for k in np.flatnonzero((gap < 0.0).any(axis=1)):
        near = [solids[j] for j in np.flatnonzero(gap[k] < 0.0)]
        depth[k] = _deepest(fcl_pieces(objects[k], T_world_object[k]), near)
    return depth


def _deepest(a: list[fcl.CollisionObject], b: list[fcl.CollisionObject]) -> float:
    """The largest penetration depth, m, of python-fcl contacts (up to 16 a pair) between
    any shape of ``a`` and any of ``b``; 0 where none touch."""
    request = fcl.CollisionRequest(num_max_contacts=16, enable_contact=True)
    deepest = 0.0
    for pa in a:
        for pb in b:
            result = fcl.CollisionResult()
            if fcl.collide(pa, pb, request, result):
                deepest = max(deepest, *(c.penetration_depth for c in result.contacts))
    return deepest


def _transform(T: np.ndarray) -> fcl.Transform:
    return fcl.Transform(T[:3, :3], T[:3, 3])
