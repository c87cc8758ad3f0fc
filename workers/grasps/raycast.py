"""Batched ray casts against the prepared mesh: the jaws closing onto the object."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh


@dataclass(frozen=True)
class JawContacts:
    """Where two closing jaws meet the surface.

    contacts : (..., 2, 3) float64, object frame; contact 0 is met by the jaw on the -axis side
    normals : (..., 2, 3) float64, outward unit face normals at the contacts
    valid : (...) bool, both jaws met a surface from outside, in order along the axis
    """

    contacts: np.ndarray
    normals: np.ndarray
    valid: np.ndarray


def first_hits(
    mesh: trimesh.Trimesh, origins: np.ndarray, directions: np.ndarray, max_distance: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First surface hit of each ray, all rays in one call (embree when installed).

    origins, directions : (n, 3) float64, directions unit. Returns ``(distance (n,),
    face (n,) int64, hit (n,) bool)``; a hit farther than ``max_distance`` counts as none.
    """
    n = len(origins)
    if n == 0:
        return np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool)
    face = np.asarray(mesh.ray.intersects_first(origins, directions), dtype=np.int64)
    hit = face >= 0
    # distance along the ray to the hit triangle's plane, in float64 (embree works in float32)
    safe = np.where(hit, face, 0)
    normal = mesh.face_normals[safe]
    on_plane = mesh.triangles[safe, 0]
    denom = np.einsum("ij,ij->i", normal, directions)
    ok = hit & (np.abs(denom) > 1e-12)
    distance = np.where(
        ok, np.einsum("ij,ij->i", normal, on_plane - origins) / np.where(ok, denom, 1.0), np.inf
    )
    hit = ok & (distance <= max_distance) & (distance >= -1e-9)
    return distance, face, hit


def close_jaws(
    mesh: trimesh.Trimesh, centres: np.ndarray, axes: np.ndarray, width: float
) -> JawContacts:
    """Close two jaws from ``centres -/+ axes * width / 2`` towards the centres.

    centres, axes : (n, 3) float64, object frame, axes unit.
    """
    half = 0.5 * width
    origins = np.concatenate([centres - half * axes, centres + half * axes])
    directions = np.concatenate([axes, -axes])
    distance, face, hit = first_hits(mesh, origins, directions, width)
    n = len(centres)
    contacts = (origins + distance[:, None] * directions) if n else origins
    contacts = np.where(hit[:, None], contacts, 0.0)
    normals = mesh.face_normals[np.where(hit, face, 0)] if n else np.zeros((0, 3))
    # a jaw that starts inside material meets the surface from behind: no grasp there
    front = np.einsum("ij,ij->i", normals, directions) < 0
    ok = (hit & front).reshape(2, n).all(axis=0)
    ordered = distance[:n] <= width - distance[n:]
    contacts = np.stack([contacts[:n], contacts[n:]], axis=1)
    normals = np.stack([normals[:n], normals[n:]], axis=1)
    return JawContacts(contacts, normals, ok & ordered)
