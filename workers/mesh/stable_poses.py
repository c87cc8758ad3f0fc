"""Stable resting poses on the table (SPEC §2)."""

from __future__ import annotations

import numpy as np
import trimesh

from gpnet_datagen.schemas.config import StablePoseConfig
from gpnet_datagen.schemas.errors import MeshError


def stable_poses(
    mesh: trimesh.Trimesh, config: StablePoseConfig, table_z: float, object_id: str = ""
) -> tuple[np.ndarray, np.ndarray]:
    """Quasi-static toppling on the convex hull, as Dex-Net's meshpy does.

    ``mesh`` is in the object frame with its centre of mass at the origin.
    Returns ``T_world_object`` (P, 4, 4) float64 (lowest point on ``z = table_z``, centre of
    mass above the world origin) and probabilities (P,) float64, most probable first;
    P <= ``config.max_poses``, every probability >= ``config.min_probability`` (when no pose
    reaches it, the single most probable one).
    """
    # trimesh builds each kept pose with a mesh copy in a Python loop: let it drop the
    # improbable ones first (it keeps p > threshold, so stay just under the SPEC's p >= min)
    threshold = config.min_probability * (1.0 - 1e-9)
    transforms, probabilities = trimesh.poses.compute_stable_poses(
        mesh, center_mass=np.zeros(3), sigma=0.0, n_samples=1, threshold=threshold
    )
    if len(probabilities) == 0:  # a near-sphere: the slow path, every facet a pose
        transforms, probabilities = trimesh.poses.compute_stable_poses(
            mesh, center_mass=np.zeros(3), sigma=0.0, n_samples=1
        )
    transforms = np.asarray(transforms, dtype=np.float64).reshape(-1, 4, 4)
    probabilities = np.asarray(probabilities, dtype=np.float64).reshape(-1)
    # stable sort on -p keeps trimesh's deterministic order among ties
    order = np.argsort(-probabilities, kind="stable")
    keep = order[probabilities[order] >= config.min_probability][: config.max_poses]
    if keep.size == 0 and order.size:
        # a near-sphere spreads its probability over many facets, none above the threshold;
        # it still rests somewhere, so keep its most probable pose rather than lose it
        keep = order[:1]
    if keep.size == 0:
        raise MeshError("the convex hull yields no resting pose", object_id, "no_stable_pose")
    transforms = transforms[keep].copy()
    hull = mesh.convex_hull.vertices
    lowest = np.einsum("pij,nj->pni", transforms[:, :3, :3], hull)[..., 2].min(axis=1)
    transforms[:, 0, 3] = 0.0
    transforms[:, 1, 3] = 0.0
    transforms[:, 2, 3] = table_z - lowest
    return transforms, probabilities[keep]
