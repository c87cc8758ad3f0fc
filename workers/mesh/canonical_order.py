"""Canonical order of a mesh's vertices and faces, so that the bytes made from a body depend
on its geometry, not on the order in which a library (manifold3d, trimesh, qhull) emits it."""

from __future__ import annotations

import numpy as np
import trimesh


def canonical_points(points: np.ndarray) -> np.ndarray:
    """(n, 3) float64 ``points`` sorted lexicographically by (x, y, z); a new array."""
    points = np.asarray(points, dtype=np.float64)
    return points[np.lexsort(points.T[::-1])]


def canonical_mesh(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """The same surface with vertices sorted by (x, y, z) and faces sorted by their vertex
    indices, each face starting at its smallest index (its winding, so its normal, kept).

    Two meshes with the same vertices and triangles in any order give identical arrays.
    """
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    order = np.lexsort(vertices.T[::-1])
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    faces = rank[np.asarray(mesh.faces, dtype=np.int64)]
    start = np.argmin(faces, axis=1)
    faces = faces[np.arange(len(faces))[:, None], (start[:, None] + np.arange(3)) % 3]
    faces = faces[np.lexsort(faces.T[::-1])]
    return trimesh.Trimesh(vertices[order], faces, process=False)
