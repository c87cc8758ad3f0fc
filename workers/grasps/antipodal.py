"""Antipodal grasp sampling, the best of k closing axes per contact (SPEC §3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from gpnet_datagen.schemas.config import ForceClosureConfig, SamplingConfig
from gpnet_datagen.workers.frames import normalize, tangent_basis
from gpnet_datagen.workers.grasps.force_closure import draw_perturbations, robust_epsilon
from gpnet_datagen.workers.grasps.raycast import close_jaws, first_hits


@dataclass(frozen=True)
class Candidates:
    """The k candidate grasps of each of n sampled surface points (object frame).

    points : (n, 3) sampled contacts c1; axes : (n, k, 3) candidate closing axes
    contacts, normals : (n, k, 2, 3) the jaws' contacts and outward normals
    valid : (n, k) both jaws met the surface, contacts at least the minimum distance apart
    epsilon : (n, k) robust force closure, 0 where not valid
    """

    points: np.ndarray
    axes: np.ndarray
    contacts: np.ndarray
    normals: np.ndarray
    valid: np.ndarray
    epsilon: np.ndarray

    def best(self) -> tuple[np.ndarray, np.ndarray]:
        """Index (n,) of the highest-ε valid candidate per point, and whether one exists (n,)."""
        score = np.where(self.valid, self.epsilon, -1.0)
        return np.argmax(score, axis=1), self.valid.any(axis=1)


def sample_surface(
    mesh: trimesh.Trimesh, count: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Points uniform by area: ``(points (count, 3), face (count,) int64)``."""
    cdf = np.cumsum(mesh.area_faces)
    face = np.minimum(np.searchsorted(cdf, rng.uniform(0.0, cdf[-1], count)), len(cdf) - 1)
    u, v = rng.uniform(size=(2, count))
    flip = u + v > 1.0
    u, v = np.where(flip, 1.0 - u, u), np.where(flip, 1.0 - v, v)
    tri = mesh.triangles[face]
    points = tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0])
    return points, face


def cone_axes(
    inward: np.ndarray, count: int, friction: float, rng: np.random.Generator
) -> np.ndarray:
    """``count`` axes per normal in its friction cone (n, count, 3), unit:
    ``v = normalise(n + r cosθ t1 + r sinθ t2)``, r ~ U[0, μ_s], θ ~ U[0, 2π)."""
    t1, t2 = tangent_basis(inward)
    r = rng.uniform(0.0, friction, (len(inward), count, 1))
    theta = rng.uniform(0.0, 2.0 * np.pi, (len(inward), count, 1))
    v = inward[:, None] + r * (np.cos(theta) * t1[:, None] + np.sin(theta) * t2[:, None])
    return normalize(v)[0]


def evaluate_candidates(
    mesh: trimesh.Trimesh,
    points: np.ndarray,
    axes: np.ndarray,
    sampling: SamplingConfig,
    closure: ForceClosureConfig,
    rng: np.random.Generator,
    max_width: float = np.inf,
) -> Candidates:
    """The grasps the jaws make for each point and candidate axis, and their ε.

    The far jaw closes from ``search_width`` beyond the point; the grasp is then the one the
    two jaws make when they close about the midpoint, as in every Monte Carlo draw. The k
    candidates of a point share their Monte Carlo draws, so that their ε compare fairly.
    """
    n, k, _ = axes.shape
    flat_axes = axes.reshape(-1, 3)
    near = np.repeat(points, k, axis=0) - sampling.jaw_standoff * flat_axes
    far_start = near + sampling.search_width * flat_axes
    distance, _, hit = first_hits(mesh, far_start, -flat_axes, sampling.search_width)
    far = far_start - distance[:, None] * flat_axes
    centres = 0.5 * (np.repeat(points, k, axis=0) + far)
    jaws = close_jaws(mesh, centres, flat_axes, sampling.search_width)
    contacts = jaws.contacts
    apart = np.linalg.norm(contacts[:, 1] - contacts[:, 0], axis=-1)
    valid = hit & jaws.valid & (apart >= sampling.min_contact_distance) & (apart <= max_width)
    grasp_centres = contacts.mean(axis=1)
    grasp_axes, _ = normalize(contacts[:, 1] - contacts[:, 0])
    group = np.repeat(np.arange(n), k)
    perturbations = draw_perturbations(closure, n, rng)
    epsilon = np.zeros(n * k)
    idx = np.flatnonzero(valid)
    epsilon[idx] = robust_epsilon(
        mesh,
        grasp_centres[idx],
        grasp_axes[idx],
        perturbations,
        group[idx],
        sampling.search_width,
        sampling.min_contact_distance,
    )
    return Candidates(
        points,
        axes,
        contacts.reshape(n, k, 2, 3),
        jaws.normals.reshape(n, k, 2, 3),
        valid.reshape(n, k),
        epsilon.reshape(n, k),
    )


@dataclass(frozen=True)
class SampledGrasps:
    """One grasp per contact point, object frame.

    contacts, normals : (G, 2, 3) float64 (normals outward); epsilon : (G,) float64
    """

    contacts: np.ndarray
    normals: np.ndarray
    epsilon: np.ndarray


def sample_grasps(
    mesh: trimesh.Trimesh,
    sampling: SamplingConfig,
    closure: ForceClosureConfig,
    rng: np.random.Generator,
    max_width: float = np.inf,
) -> SampledGrasps:
    """Rounds of ``points_per_round`` surface points until ``target_grasps`` are found or
    ``max_rounds`` have run; each point keeps its best-ε axis (SPEC §3). A candidate wider
    than ``max_width`` (the hand's opening, SPEC §12) is not one."""
    found: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    total = 0
    for _ in range(sampling.max_rounds):
        points, face = sample_surface(mesh, sampling.points_per_round, rng)
        axes = cone_axes(
            -mesh.face_normals[face], sampling.axes_per_contact, sampling.sampling_friction, rng
        )
        candidates = evaluate_candidates(mesh, points, axes, sampling, closure, rng, max_width)
        best, ok = candidates.best()
        rows = np.flatnonzero(ok)
        pick = best[rows]
        found.append(
            (
                candidates.contacts[rows, pick],
                candidates.normals[rows, pick],
                candidates.epsilon[rows, pick],
            )
        )
        total += len(rows)
        if total >= sampling.target_grasps:
            break
    contacts, normals, epsilon = (np.concatenate(parts) for parts in zip(*found, strict=True))
    keep = slice(0, sampling.target_grasps)
    return SampledGrasps(contacts[keep], normals[keep], epsilon[keep])
