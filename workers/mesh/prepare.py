"""Mesh preparation (SPEC §1): repair, fuse, check, rescale (to a drawn width, or none, and
never past the largest extent allowed), centre."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from gpnet_datagen.schemas.config import MeshConfig
from gpnet_datagen.schemas.errors import MeshError
from gpnet_datagen.workers.mesh.canonical_order import canonical_mesh, canonical_points
from gpnet_datagen.workers.mesh.fuse import fuse_pieces, nearly_convex
from gpnet_datagen.workers.mesh.mesh_io import RawMesh


@dataclass(frozen=True)
class PreparedMesh:
    """A single watertight body in the object frame (metres, origin at the centre of mass).

    center_of_mass : (3,) float64, in the scaled source frame
    convex_pieces : the source's pieces, (n_k, 3) float64 vertices each in the object frame,
        where the source is a decomposition into two or more convex pieces; else None. The
        mesh and the pieces are in canonical order (:mod:`workers.mesh.canonical_order`).
    width : the smallest extent of the oriented bounding box, m, after rescaling
    size_cap : the factor by which ``mesh.max_extent`` scaled the object down (1: it did not)
    extent : the largest extent of the oriented bounding box, m, after rescaling
    """

    mesh: trimesh.Trimesh
    scale: float
    center_of_mass: np.ndarray
    width: float
    source_pieces: int
    convex_pieces: list[np.ndarray] | None = None
    size_cap: float = 1.0
    extent: float = 0.0


def prepare_mesh(raw: RawMesh, config: MeshConfig, rng: np.random.Generator) -> PreparedMesh:
    """Turn a raw source into the prepared body, or raise :class:`MeshError` saying why."""
    oid = raw.object_id
    if len(raw.faces) == 0:
        raise MeshError("the mesh has no faces", oid, "no_faces")
    if len(raw.faces) > config.max_faces:
        raise MeshError(
            f"{len(raw.faces)} faces exceed mesh.max_faces={config.max_faces}; simplify it first",
            oid,
            "too_many_faces",
        )
    if not np.isfinite(raw.vertices).all():
        bad = int((~np.isfinite(raw.vertices)).any(axis=1).sum())
        raise MeshError(f"{bad} vertices are NaN or infinite", oid, "non_finite_vertices")
    if raw.faces.min() < 0 or raw.faces.max() >= len(raw.vertices):
        raise MeshError("faces index vertices that do not exist", oid, "unreadable")
    body, solid = _single_body(clean_mesh(raw.vertices, raw.faces, oid), config, oid)
    extents = np.sort(body.bounding_box_oriented.primitive.extents)
    width = float(extents[0])
    if config.rescale == "smallest_extent":
        target = rng.uniform(config.width_min, config.width_max)
        scale = target / width if width > 0 else np.inf
    else:
        scale = config.source_unit
        target = width * scale
    size_cap = min(1.0, config.max_extent / (float(extents[-1]) * scale)) if width > 0 else 1.0
    scale *= size_cap
    if not config.scale_factor_min <= scale <= config.scale_factor_max:
        raise MeshError(
            f"rescaling a {width:.3g}-unit-wide source to {width * scale:.3g} m needs a factor "
            f"of {scale:.3g}, outside [{config.scale_factor_min:g}, "
            f"{config.scale_factor_max:g}] (check the file's units)",
            oid,
            "scale_out_of_range",
        )
    com = np.asarray(body.center_mass, dtype=np.float64)
    vertices = (body.vertices - com) * scale
    prepared = trimesh.Trimesh(vertices, body.faces, process=False)
    convex = None
    if len(solid) > 1 and all(nearly_convex(p, config.convex_piece_tolerance) for p in solid):
        convex = sorted(
            (canonical_points((np.asarray(piece.vertices) - com) * scale) for piece in solid),
            key=lambda points: tuple(points[0]),
        )
    width = float(target * size_cap)
    extent = float(extents[-1] * scale)
    return PreparedMesh(prepared, float(scale), com, width, len(solid), convex, size_cap, extent)


def clean_mesh(vertices: np.ndarray, faces: np.ndarray, oid: str) -> trimesh.Trimesh:
    """Positions and faces only, duplicate vertices merged, degenerate faces dropped."""
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    mesh.update_faces(mesh.nondegenerate_faces() & mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) == 0:
        raise MeshError("no faces left after removing degenerate ones", oid, "no_faces")
    return mesh


def solid_pieces(mesh: trimesh.Trimesh, config: MeshConfig, oid: str) -> list[trimesh.Trimesh]:
    """The watertight pieces of a cleaned source that enclose a volume (debris dropped).

    A convex piece of a decomposition with holes is replaced by its hull. Raises
    :class:`MeshError` when no piece encloses a volume or a piece cannot be closed (a hull
    would fill in a piece that is not convex: a handle's open tube, a scan's open shell).
    """
    pieces = mesh.split(only_watertight=False)
    box_volume = float(np.prod(np.maximum(mesh.extents, 1e-300)))
    solid = [p for p in pieces if _volume(p) > config.min_piece_volume * box_volume]
    if not solid:
        raise MeshError(
            "no piece encloses a volume (an open surface or flat sheet?)",
            oid,
            "non_positive_volume",
        )
    for index, piece in enumerate(solid):
        if not piece.is_watertight:
            trimesh.repair.fill_holes(piece)
        if (
            not piece.is_watertight
            and len(solid) > 1
            and nearly_convex(piece, config.convex_piece_tolerance)
        ):
            # a convex piece of a decomposition with a hole: its hull is the piece it meant
            solid[index] = piece = piece.convex_hull
        if not piece.is_watertight:
            raise MeshError(
                f"a piece of {len(piece.faces)} faces has holes that could not be closed"
                + (" and is not convex (its hull would fill it in)" if len(solid) > 1 else ""),
                oid,
                "not_watertight",
            )
        trimesh.repair.fix_normals(piece)
    return solid


def _single_body(
    mesh: trimesh.Trimesh, config: MeshConfig, oid: str
) -> tuple[trimesh.Trimesh, list[trimesh.Trimesh]]:
    """The one watertight body of positive volume the mesh makes, and the solid pieces it was
    made of."""
    solid = solid_pieces(mesh, config, oid)
    if len(solid) == 1:
        body = solid[0]
    else:
        bodies = fuse_pieces(
            solid, config.fuse_dilation * float(mesh.extents.min()), config.convex_piece_tolerance
        )
        # a union may leave a body of no triangles: nothing to weigh, and python-fcl's
        # distance to an empty model crashes the process
        bodies = [b for b in bodies if len(b.faces)]
        if not bodies:
            raise MeshError(
                f"{len(solid)} pieces fuse into no body of any volume", oid, "non_positive_volume"
            )
        if len(bodies) > 1 and shells_connected(bodies, config.shell_gap * _smallest(mesh)):
            # shells a hair apart (a handle modelled on its own, a lid) move as one body
            bodies = [trimesh.util.concatenate(bodies)]
        if len(bodies) != 1:
            volumes = ", ".join(f"{b.volume / bodies[0].volume:.2%}" for b in bodies[1:6])
            raise MeshError(
                f"{len(solid)} pieces fuse into {len(bodies)} separate bodies (the others hold "
                f"{volumes} of the largest one's volume)",
                oid,
                "multiple_bodies",
            )
        body = bodies[0]
    body = canonical_mesh(body)  # its arrays follow from its geometry, whatever made it
    if not body.is_watertight:
        raise MeshError("the fused body is not watertight", oid, "not_watertight")
    if not body.volume > 0:
        raise MeshError(f"volume {body.volume:.3g} is not positive", oid, "non_positive_volume")
    return body, solid


def shells_connected(shells: list[trimesh.Trimesh], gap: float) -> bool:
    """Whether ``shells`` form one group when shells closer than ``gap`` (touching or
    intersecting included) are linked: python-fcl distances between each pair."""
    managers = []
    for shell in shells:
        manager = trimesh.collision.CollisionManager()
        manager.add_object("shell", shell)
        managers.append(manager)
    group = list(range(len(shells)))

    def root(k: int) -> int:
        while group[k] != k:
            k = group[k]
        return k

    for a in range(len(shells)):
        for b in range(a + 1, len(shells)):
            if managers[a].min_distance_other(managers[b]) <= gap:
                group[root(b)] = root(a)
    return len({root(k) for k in range(len(shells))}) == 1


def _smallest(mesh: trimesh.Trimesh) -> float:
    """The smallest extent of the oriented bounding box (the one that is rescaled)."""
    return float(np.min(mesh.bounding_box_oriented.primitive.extents))


def _volume(piece: trimesh.Trimesh) -> float:
    """Enclosed volume, whatever the winding; 0 for a sheet."""
    if len(piece.faces) < 4:
        return 0.0
    return abs(float(piece.volume))
