"""Fusing the pieces of a convex decomposition into one watertight body (manifold3d)."""

from __future__ import annotations

import manifold3d as mf
import numpy as np
import trimesh

from gpnet_datagen.workers.mesh.canonical_order import canonical_mesh


def fuse_pieces(
    pieces: list[trimesh.Trimesh], dilation: float, convex_tolerance: float
) -> list[trimesh.Trimesh]:
    """Boolean union of ``pieces``; returns the bodies of the result, largest first, each
    simplified and in canonical order (:func:`canonical_mesh`).

    Convex pieces (:func:`nearly_convex` within ``convex_tolerance``) are first replaced by
    their hulls pushed outward by ``dilation`` (source units): the pieces of a decomposition
    meet face to face, and a union of faces that merely touch (to float precision) leaves the
    pieces apart. Other pieces are used as they are.
    """
    solids = [
        _dilated_hull(p, dilation) if nearly_convex(p, convex_tolerance) else _to_manifold(p)
        for p in pieces
    ]
    # each body simplified at manifold's own tolerance (4.x leaves a few vertices that its
    # union made redundant) and put in canonical order: its arrays follow from its geometry
    union = mf.Manifold.batch_boolean(solids, mf.OpType.Add)
    bodies = [canonical_mesh(_to_trimesh(body.simplify(0.0))) for body in union.decompose()]
    return sorted(bodies, key=lambda body: -body.volume)


def nearly_convex(piece: trimesh.Trimesh, tolerance: float) -> bool:
    """Whether ``piece`` is convex up to ``tolerance``: its hull exceeds its volume by at most
    that fraction, or, where it has holes (no volume to compare), no vertex or triangle centre
    lies deeper inside its hull than that fraction of the hull's largest extent (the centres
    find a tube's inner wall, whose vertices all lie on the hull's end faces). trimesh's
    ``is_convex`` is exact, and refuses the pieces of a decomposition that lie a hair off their
    hulls."""
    if piece.is_convex:
        return True
    hull = piece.convex_hull
    if piece.is_watertight:
        return bool(hull.volume <= abs(piece.volume) * (1.0 + tolerance))
    limit = tolerance * float(hull.extents.max())
    normals = hull.face_normals
    offsets = np.einsum("ij,ij->i", normals, hull.triangles[:, 0])
    points = np.concatenate([piece.vertices, piece.triangles_center])
    for start in range(0, len(points), 1024):  # (1024, F) depths at a time
        block = points[start : start + 1024]
        if (offsets[None] - block @ normals.T).min(axis=1).max() > limit:
            return False  # a vertex this deep inside: a tube, a cup, not a convex shell
    return True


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
