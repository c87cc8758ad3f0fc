"""Robust force closure ε by Monte Carlo over pose and friction noise (SPEC §4)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from gpnet_datagen.schemas.config import ForceClosureConfig
from gpnet_datagen.workers.frames import normalize, rotations_from_vectors
from gpnet_datagen.workers.grasps.raycast import close_jaws


@dataclass(frozen=True)
class Perturbations:
    """Monte Carlo draws for ``m`` groups of grasps (grasps of one group share their draws).

    grasp_rotation, object_rotation : (D, m, 3, 3) float64
    grasp_translation, object_translation : (D, m, 3) float64, metres
    friction : (D, m) float64, clipped at 0
    """

    grasp_rotation: np.ndarray
    grasp_translation: np.ndarray
    object_rotation: np.ndarray
    object_translation: np.ndarray
    friction: np.ndarray


def draw_perturbations(
    config: ForceClosureConfig, groups: int, rng: np.random.Generator
) -> Perturbations:
    """Draw ``config.num_draws`` perturbations for each of ``groups`` groups."""
    shape = (config.num_draws, groups)
    return Perturbations(
        rotations_from_vectors(rng.normal(0.0, config.grasp_rotation_sigma, (*shape, 3))),
        rng.normal(0.0, config.grasp_translation_sigma, (*shape, 3)),
        rotations_from_vectors(rng.normal(0.0, config.object_rotation_sigma, (*shape, 3))),
        rng.normal(0.0, config.object_translation_sigma, (*shape, 3)),
        np.maximum(rng.normal(config.friction_mean, config.friction_sigma, shape), 0.0),
    )


def in_force_closure(
    contacts: np.ndarray, normals: np.ndarray, friction: np.ndarray | float
) -> np.ndarray:
    """Nguyen's two-contact test: each inward normal within atan(μ) of the contact line.

    contacts, normals : (..., 2, 3) float64 (normals outward); friction broadcasts to (...).
    """
    line, valid = normalize(contacts[..., 1, :] - contacts[..., 0, :])
    cos0 = -np.sum(normals[..., 0, :] * line, axis=-1)
    cos1 = np.sum(normals[..., 1, :] * line, axis=-1)
    cos_cone = 1.0 / np.sqrt(1.0 + np.square(friction))
    return valid & (np.minimum(cos0, cos1) >= cos_cone)


def worst_contact_angle(contacts: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """The larger of the two angles between inward normal and contact line, radians (...)."""
    line, _ = normalize(contacts[..., 1, :] - contacts[..., 0, :])
    cos0 = -np.sum(normals[..., 0, :] * line, axis=-1)
    cos1 = np.sum(normals[..., 1, :] * line, axis=-1)
    return np.arccos(np.clip(np.minimum(cos0, cos1), -1.0, 1.0))


def robust_epsilon(
    mesh: trimesh.Trimesh,
    centres: np.ndarray,
    axes: np.ndarray,
    perturbations: Perturbations,
    group: np.ndarray,
    search_width: float,
    min_contact_distance: float,
) -> np.ndarray:
    """ε of each grasp: the fraction of draws in force closure, every draw's jaws closed anew.

    centres, axes : (n, 3) float64, object frame (origin at the centre of mass, about which
    the object noise rotates); group : (n,) int64 index into the perturbation groups.
    All n x D jaw closings are cast in one batch. Returns (n,) float64 in [0, 1].
    """
    draws = perturbations.friction.shape[0]
    if len(centres) == 0:
        return np.zeros(0)
    rg = perturbations.grasp_rotation[:, group]  # (D, n, 3, 3)
    ro = perturbations.object_rotation[:, group]
    # grasp noise rotates about the grasp centre; object noise moves the object, which is the
    # inverse motion of the grasp in the object frame
    centre = centres[None] + perturbations.grasp_translation[:, group]
    axis = np.einsum("dnij,nj->dni", rg, axes)
    centre = np.einsum("dnji,dnj->dni", ro, centre - perturbations.object_translation[:, group])
    axis = np.einsum("dnji,dnj->dni", ro, axis)
    jaws = close_jaws(mesh, centre.reshape(-1, 3), axis.reshape(-1, 3), search_width)
    contacts = jaws.contacts.reshape(draws, -1, 2, 3)
    normals = jaws.normals.reshape(draws, -1, 2, 3)
    apart = np.linalg.norm(contacts[..., 1, :] - contacts[..., 0, :], axis=-1)
    ok = jaws.valid.reshape(draws, -1) & (apart >= min_contact_distance)
    closure = ok & in_force_closure(contacts, normals, perturbations.friction[:, group])
    return closure.mean(axis=0)
