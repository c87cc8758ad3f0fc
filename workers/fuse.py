"""Fusing the pieces of a convex decomposition into one watertight body (manifold3d)."""

from __future__ import annotations

import manifold3d as mf
import numpy as np
import trimesh


def fuse_pieces(pieces: list[trimesh.Trimesh], dilation: float) -> list[trimesh.Trimesh]:
    """Boolean union of ``pieces``; returns the bodies of the result, largest first.

    Convex pieces are first pushed outward by ``dilation`` (source units): the pieces of a
    decomposition meet face to face, and a union of faces that merely touch (to float
    precision) leaves the pieces apart. Non-convex pieces are used as they are.
    """
    solids = [_dilated_hull(p, dilation) if p.is_convex else _to_manifold(p) for p in pieces]
    union = mf.Manifold.batch_boolean(solids, mf.OpType.Add)
    bodies = [_to_trimesh(body) for body in union.decompose()]
    return sorted(bodies, key=lambda body: -body.volume)


def _dilated_hull(piece: trimesh.Trimesh, dilation: float) -> mf.Manifold:
    hull = piece.convex_hull
    return mf.Manifold.hull_points(hull.vertices + dilation * hull.vertex_normals)


def _to_manifold(piece: trimesh.Trimesh) -> mf.Manifold:
    mesh = mf.Mesh64(
        vert_properties=np.ascontiguousarray(piece.vertices, dtype=np.float64),
        tri_verts=np.ascontiguousarray(piece.faces, dtype=np.uint64),
    )
    return mf.Manifold(mesh)


def _to_trimesh(body: mf.Manifold) -> trimesh.Trimesh:
    mesh = body.to_mesh64()
    return trimesh.Trimesh(
        np.asarray(mesh.vert_properties)[:, :3].astype(np.float64),
        np.asarray(mesh.tri_verts).astype(np.int64),
        # manifold's output is manifold by construction; merging near-coincident vertices
        # (trimesh's processing) can pinch it and break watertightness
        process=False,
    )
