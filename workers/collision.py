"""Exact convex pieces that stand in for an object in physics (SPEC §2a).

One implementation for every simulation of an object: the stable-pose settle of the
annotation, the audit's lift tests and scenes. In order of preference:
- the source's own convex pieces, where it is a convex decomposition (exact: the prepared body
  is their union, grown by the fusing dilation);
- the convex hull, where its volume exceeds the body's by at most ``convex_tolerance``;
- CoACD's decomposition, at the first concavity threshold whose pieces stay within
  ``max_outward_error`` of the surface.
Each result records its outward error: the largest distance of the pieces outside the
surface, measured at their vertices and at points sampled on them.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Literal

import numpy as np
import trimesh

from gpnet_datagen.schemas.config import CollisionConfig

log = logging.getLogger(__name__)

Method = Literal["source_pieces", "hull", "coacd"]


@dataclass(frozen=True)
class CollisionBodies:
    """pieces : list of (n_k, 3) float64 vertices of convex hulls, object frame, metres
    outward_error : metres the pieces reach outside the surface at most (0 when inside)"""

    pieces: list[np.ndarray]
    method: Method
    outward_error: float


def collision_bodies(
    mesh: trimesh.Trimesh,
    source_pieces: list[np.ndarray] | None,
    config: CollisionConfig,
    rng: np.random.Generator,
) -> CollisionBodies:
    """The convex pieces of ``mesh`` (object frame); ``source_pieces`` are the vertices of
    the source's convex pieces in the object frame, where it is a decomposition."""
    candidates: list[tuple[Method, list[np.ndarray]]] = []
    if source_pieces is not None and len(source_pieces) > 1:
        candidates.append(("source_pieces", [_hull_vertices(p) for p in source_pieces]))
    hull = mesh.convex_hull
    if hull.volume <= mesh.volume * (1.0 + config.convex_tolerance):
        candidates.append(("hull", [np.asarray(hull.vertices, dtype=np.float64)]))
    best: CollisionBodies | None = None
    for method, pieces in candidates:
        error = outward_error(mesh, pieces, config.error_samples, rng)
        if error <= config.max_outward_error:
            return CollisionBodies(pieces, method, error)
        if best is None or error < best.outward_error:
            best = CollisionBodies(pieces, method, error)
    for threshold in config.coacd_thresholds:
        pieces = _coacd(mesh, threshold, int(rng.integers(2**31)))
        error = outward_error(mesh, pieces, config.error_samples, rng)
        log.debug("CoACD at %.3g: %d pieces, %.3g m outside", threshold, len(pieces), error)
        if best is None or error < best.outward_error:
            best = CollisionBodies(pieces, "coacd", error)
        if error <= config.max_outward_error:
            break
    assert best is not None  # coacd_thresholds holds at least one threshold
    return best


def outward_error(
    mesh: trimesh.Trimesh, pieces: list[np.ndarray], samples: int, rng: np.random.Generator
) -> float:
    """The largest distance (m) of ``pieces`` outside ``mesh``: at every hull vertex and at
    ``samples`` points spread over the pieces' surfaces by area."""
    hulls = [trimesh.convex.convex_hull(p) for p in pieces]
    areas = np.array([h.area for h in hulls])
    counts = np.maximum(1, np.round(samples * areas / areas.sum()).astype(int))
    points = [h.vertices for h in hulls]
    points += [
        trimesh.sample.sample_surface(h, int(n), seed=rng)[0]
        for h, n in zip(hulls, counts, strict=True)
    ]
    cloud = np.concatenate(points)
    outside = ~mesh.contains(cloud)
    if not outside.any():
        return 0.0
    _, distance, _ = trimesh.proximity.closest_point(mesh, cloud[outside])
    return float(distance.max())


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
    return [_hull_vertices(np.asarray(vertices)) for vertices, _ in parts]
