"""Exact convex pieces that stand in for an object in physics (SPEC §2a).

One implementation for every simulation of an object: the stable-pose settle of the
annotation, the audit's lift tests and scenes. In order of preference:
- the source's own convex pieces, where it is a convex decomposition (exact: the prepared body
  is their union, grown by the fusing dilation);
- the convex hull, where its volume exceeds the body's by at most ``convex_tolerance``;
- CoACD's decomposition at the first concavity threshold whose pieces stay within
  ``max_outward_error`` of the surface (a piece may bridge a concavity up to that far: SPEC
  §11); the later thresholds are the finer passes, tried while the time cap allows. Where
  none holds, the object fails as ``collision_body_inexact``: pieces are never pulled in or
  dropped, since a body smaller than the object is not the object (SPEC §11).
Each result records its outward error (the largest distance of the pieces outside the
surface, measured at their vertices and at points sampled on and in them) and the pieces'
volume relative to the mesh's.

A decomposition depends on the mesh and the settings alone: its random draws come from a
generator seeded by their content (:func:`body_rng`), never by the run, so that it can be
made once, kept in a content-addressed cache (``storage/collision_cache.py``) and reused by
every later run. Where neither the source's pieces nor the hull stand in for the mesh and no
stage of the run needs exact pieces (no scenes), it is not made at all ("deferred"); the
audit makes it later from the stored mesh, the same bytes (SPEC §11).
"""

from __future__ import annotations

import hashlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import trimesh

from gpnet_datagen.schemas.config import CollisionConfig
from gpnet_datagen.schemas.errors import MeshError

log = logging.getLogger(__name__)

Method = Literal["source_pieces", "hull", "coacd", "deferred"]
Decompose = Callable[[trimesh.Trimesh, CollisionConfig, str], "CollisionBodies"]


@dataclass(frozen=True)
class CollisionBodies:
    """pieces : list of (n_k, 3) float64 vertices of convex hulls, object frame, metres
    outward_error : metres the pieces reach outside the surface at most (0 when inside)
    hulls : each piece's hull as :func:`workers.physics.physics.piece_hulls` gives it (vertices
    (m_k, 3) float64, outward triangles (f_k, 3)), made once when the pieces were measured"""

    pieces: list[np.ndarray]
    method: Method
    outward_error: float
    hulls: list[tuple[np.ndarray, np.ndarray]]
    volume_ratio: float = 1.0


def collision_bodies(
    mesh: trimesh.Trimesh,
    source_pieces: list[np.ndarray] | None,
    config: CollisionConfig,
    object_id: str = "",
    exact: bool = True,
    decomposer: Decompose | None = None,
) -> CollisionBodies:
    """The convex pieces of ``mesh`` (object frame); ``source_pieces`` are the vertices of
    the source's convex pieces in the object frame, where it is a decomposition. Where
    neither they nor the hull hold: with ``exact``, the decomposition of ``decomposer``
    (default :func:`decompose`; a cache's lookup in front of it); without, no pieces
    (method "deferred"). Raises :class:`MeshError` (``collision_body_inexact``) where no
    decomposition stays within ``config.max_outward_error``."""
    rng = body_rng(mesh, config, "candidates")
    candidates: list[tuple[Method, list[np.ndarray]]] = []
    if source_pieces is not None and len(source_pieces) > 1:
        candidates.append(("source_pieces", [_hull_vertices(p) for p in source_pieces]))
    hull = mesh.convex_hull
    if hull.volume <= mesh.volume * (1.0 + config.convex_tolerance):
        candidates.append(("hull", [np.asarray(hull.vertices, dtype=np.float64)]))
    for method, candidate in candidates:
        hulls = _hulls(candidate)
        error = float(_errors(mesh, hulls, config.error_samples, rng).max())
        if error <= config.max_outward_error:
            return _bodies(mesh, candidate, method, error, hulls)
    if not exact:
        return CollisionBodies([], "deferred", 0.0, [], 0.0)
    return (decomposer or decompose)(mesh, config, object_id)


def decompose(
    mesh: trimesh.Trimesh, config: CollisionConfig, object_id: str = ""
) -> CollisionBodies:
    """CoACD's pieces of ``mesh`` at the first of ``config.coacd_thresholds`` whose outward
    error holds, the finer passes tried while ``config.coacd_seconds`` allow; a function of
    the mesh and the settings alone. Raises :class:`MeshError` (``collision_body_inexact``)
    where none holds."""
    rng = body_rng(mesh, config, "coacd")
    started, errors = time.perf_counter(), np.zeros(0)
    for index, threshold in enumerate(config.coacd_thresholds):
        if index and time.perf_counter() - started > config.coacd_seconds:
            break  # no finer pass past the time cap
        pieces = _coacd(mesh, threshold, int(rng.integers(2**31)))
        hulls = _hulls(pieces)
        errors = _errors(mesh, hulls, config.error_samples, rng)
        log.debug("CoACD at %.3g: %d pieces, %.3g m outside", threshold, len(pieces), errors.max())
        if errors.max() <= config.max_outward_error:
            return _bodies(mesh, pieces, "coacd", float(errors.max()), hulls)
    raise MeshError(
        f"its convex decomposition reaches {errors.max() * 1000:.1f} mm outside the surface, "
        f"more than collision.max_outward_error ({config.max_outward_error * 1000:g} mm), "
        f"after {index + 1} pass(es) of CoACD",
        object_id,
        "collision_body_inexact",
    )


def body_rng(mesh: trimesh.Trimesh, config: CollisionConfig, stage: str) -> np.random.Generator:
    """The generator of a collision body's draws at ``stage``: seeded by the mesh's vertices
    and faces and the settings, so that the same mesh gives the same body in any run."""
    digest = hashlib.sha256()
    digest.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    digest.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    digest.update(config.model_dump_json().encode() + stage.encode())
    return np.random.default_rng(int.from_bytes(digest.digest()[:16], "little"))


def bodies_of(
    mesh: trimesh.Trimesh, pieces: list[np.ndarray], method: Method, error: float
) -> CollisionBodies:
    """The :class:`CollisionBodies` of ``pieces`` measured before (a cache's entry)."""
    return _bodies(mesh, pieces, method, error, _hulls(pieces))


def _bodies(
    mesh: trimesh.Trimesh,
    pieces: list[np.ndarray],
    method: Method,
    error: float,
    hulls: list[trimesh.Trimesh],
) -> CollisionBodies:
    volume = float(sum(h.volume for h in hulls))
    return CollisionBodies(pieces, method, error, _faces(hulls), volume / float(mesh.volume))


def outward_error(
    mesh: trimesh.Trimesh, pieces: list[np.ndarray], samples: int, rng: np.random.Generator
) -> float:
    """The largest distance (m) of ``pieces`` outside ``mesh``: at every hull vertex and at
    ``samples`` points spread over the pieces' surfaces by area."""
    return float(piece_errors(mesh, pieces, samples, rng).max())


def piece_errors(
    mesh: trimesh.Trimesh, pieces: list[np.ndarray], samples: int, rng: np.random.Generator
) -> np.ndarray:
    """(C,) metres each piece reaches outside ``mesh`` (0 where it stays inside), at its
    vertices and at ``samples`` points on the pieces' surfaces and as many in their volumes
    (a piece that bridges a hollow reaches furthest out inside, not on its faces)."""
    return _errors(mesh, _hulls(pieces), samples, rng)


def _hulls(pieces: list[np.ndarray]) -> list[trimesh.Trimesh]:
    return [trimesh.convex.convex_hull(p) for p in pieces]


def _faces(hulls: list[trimesh.Trimesh]) -> list[tuple[np.ndarray, np.ndarray]]:
    """The hulls as :func:`workers.physics.physics.piece_hulls` gives them."""
    return [(np.asarray(h.vertices, np.float64), np.asarray(h.faces)) for h in hulls]


def _errors(
    mesh: trimesh.Trimesh, hulls: list[trimesh.Trimesh], samples: int, rng: np.random.Generator
) -> np.ndarray:
    """:func:`piece_errors` of the pieces whose convex ``hulls`` are given."""
    areas = np.array([h.area for h in hulls])
    volumes = np.array([h.volume for h in hulls])
    on = np.maximum(1, np.round(samples * areas / areas.sum()).astype(int))
    within = np.maximum(1, np.round(samples * volumes / max(volumes.sum(), 1e-300)).astype(int))
    points, owner = [], []
    for k, hull in enumerate(hulls):
        surface = trimesh.sample.sample_surface(hull, int(on[k]), seed=rng)[0]
        points.append(np.concatenate([hull.vertices, surface, _inside(hull, int(within[k]), rng)]))
        owner.append(np.full(len(points[-1]), k))
    cloud, which = np.concatenate(points), np.concatenate(owner)
    errors = np.zeros(len(hulls))
    outside = ~mesh.contains(cloud)
    if outside.any():
        _, distance, _ = trimesh.proximity.closest_point(mesh, cloud[outside])
        np.maximum.at(errors, which[outside], distance)
    return errors


def _inside(hull: trimesh.Trimesh, count: int, rng: np.random.Generator) -> np.ndarray:
    """(count, 3) points uniform in a convex hull: a cone from the centroid over each face,
    chosen by its volume, and a point uniform in that cone."""
    centre = hull.vertices.mean(axis=0)
    cones = np.abs(np.einsum("ij,ij->i", hull.face_normals, hull.triangles[:, 0] - centre))
    weights = cones * hull.area_faces
    face = rng.choice(len(hull.faces), size=count, p=weights / weights.sum())
    a, b = rng.random((2, count, 1))
    flip = (a + b) > 1
    a, b = np.where(flip, 1 - a, a), np.where(flip, 1 - b, b)
    tri = hull.triangles[face]
    on_face = tri[:, 0] + a * (tri[:, 1] - tri[:, 0]) + b * (tri[:, 2] - tri[:, 0])
    return centre + (on_face - centre) * np.cbrt(rng.random((count, 1)))


def _hull_vertices(points: np.ndarray) -> np.ndarray:
    return np.asarray(trimesh.convex.convex_hull(points).vertices, dtype=np.float64)


def _coacd(mesh: trimesh.Trimesh, threshold: float, seed: int) -> list[np.ndarray]:
    try:
        import coacd
    except ImportError as err:  # a dependency of the package: only a broken install lacks it
        raise ImportError("exact collision bodies need CoACD: pip install coacd") from err
    coacd.set_log_level("error")
    parts = coacd.run_coacd(
        coacd.Mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)),
        threshold=threshold,
        preprocess_mode="off",  # the prepared body is watertight already
        mcts_iterations=20,
        mcts_nodes=10,
        mcts_max_depth=2,
        resolution=1000,
        seed=seed,
    )
    pieces = [np.asarray(vertices, dtype=np.float64) for vertices, _ in parts]
    # CoACD can return a flat piece (no volume: nothing to lose, and no inside to sample)
    return [_hull_vertices(p) for p in pieces if spans_volume(p)]


def spans_volume(points: np.ndarray) -> bool:
    """Whether ``points`` (n, 3) span a volume (four of them not in one plane, to 1e-9 of
    their extent)."""
    if len(points) < 4:
        return False
    centred = points - points.mean(axis=0)
    scale = float(np.abs(centred).max()) or 1.0
    return bool(np.linalg.matrix_rank(centred / scale, tol=1e-9) == 3)
