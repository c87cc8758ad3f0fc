"""Placement of a scene's objects before the settle (SPEC §9): the draws of a mode, a count and
an arranged layout.

World frame as SPEC §0. An arranged object rests in one of its stable poses, turned by a
uniform yaw, at a uniform position of the site's eroded region, clear of the objects placed
before it (python-fcl, :mod:`workers.scenes.contacts`). Every draw takes the scene's generator, in
the order the scene's seeding fixes (docs/scenes.md, section 3.10).
"""

from __future__ import annotations

import numpy as np
import trimesh

from gpnet_datagen.schemas.config import SceneConfig
from gpnet_datagen.workers.scenes.contacts import Placed, clear_of, fcl_pieces, placed
from gpnet_datagen.workers.scenes.scene_objects import SceneObject, sphere_gaps, top_z
from gpnet_datagen.workers.scenes.site import Site, site_of


def draw_mode(config: SceneConfig, rng: np.random.Generator) -> str:
    """``config.mode``, or for "mixed" "arranged" or "piled" with equal odds."""
    if config.mode != "mixed":
        return config.mode
    return ("arranged", "piled")[int(rng.integers(2))]


def draw_count(mode: str, config: SceneConfig, rng: np.random.Generator) -> int:
    """Objects to draw: arranged (and packed) uniform in [low, high]; piled (and pile)
    min(Poisson(mean) + 1, max)."""
    if mode in ("arranged", "packed"):
        low, high = config.arranged_objects
        return int(rng.integers(low, high + 1))
    return min(int(rng.poisson(config.piled_mean)) + 1, config.piled_max)


def place_arranged(
    objects: list[SceneObject], config: SceneConfig, table_z: float, rng: np.random.Generator
) -> tuple[np.ndarray, list[int]]:
    """:func:`place_on_site` on the open table at ``table_z``."""
    return place_on_site(objects, config, site_of(config, table_z), rng)


def place_on_site(
    objects: list[SceneObject], config: SceneConfig, site: Site, rng: np.random.Generator
) -> tuple[np.ndarray, list[int]]:
    """Each object in a stable pose (by probability), a uniform yaw and a uniform position of
    its centre of mass on the eroded region, lifted ``config.lift``; a try is kept when every
    placed object is at least ``config.clearance`` away (python-fcl). Returns T_world_object
    (K, 4, 4) and the indices (K,) of the objects placed, in order; the others ran out of
    tries (``config.max_object_tries`` each, ``config.max_tries`` in all). A pose whose top
    would reach past the site's free space above is a failed try."""
    half = site.size / 2.0 - config.erosion
    low, high = site.centre - half, site.centre + half
    poses: list[np.ndarray] = []
    kept: list[int] = []
    shapes: list[Placed] = []
    tries = 0
    for k, obj in enumerate(objects):
        probability = obj.probabilities / obj.probabilities.sum()
        pieces = fcl_pieces(obj)
        for _ in range(min(config.max_object_tries, config.max_tries - tries)):
            tries += 1
            stable = obj.stable_poses[rng.choice(len(probability), p=probability)]
            T = np.eye(4)
            yaw = trimesh.transformations.rotation_matrix(rng.uniform(0.0, 2.0 * np.pi), (0, 0, 1))
            T[:3, :3] = yaw[:3, :3] @ stable[:3, :3]
            T[:2, 3] = rng.uniform(low, high)
            T[2, 3] = site.lift(stable[2, 3]) + config.lift
            if top_z(obj, T) - config.lift - site.top > site.space:  # as it will rest
                continue
            near = sphere_gaps([obj, *(objects[i] for i in kept)], np.asarray([T, *poses]))
            candidates = [shapes[j] for j in np.flatnonzero(near[0, 1:] < config.clearance)]
            mover = placed(obj, pieces, T)
            if clear_of(mover, candidates, config.clearance):
                poses.append(T)
                kept.append(k)
                shapes.append(mover)
                break
    return np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4), kept
