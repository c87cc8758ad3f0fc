"""The settle of a scene's objects on its site, and the removal of those that leave it
(SPEC §9, §10).

World frame as SPEC §0. Each object is a rigid compound of its exact convex pieces
(:mod:`workers.collision`) in a world of :mod:`workers.physics` built from the scene config's
step and solver, the site's boxes its static supports; every draw gets a fresh world, since
removed bodies leak. A settle steps until every object is at rest or the time runs out.
"""

from __future__ import annotations

import numpy as np
import trimesh

from gpnet_datagen.schemas.config import SceneConfig
from gpnet_datagen.workers.physics import StaticBox, World, WorldSettings
from gpnet_datagen.workers.scene_objects import SceneObject, radius, top_z
from gpnet_datagen.workers.site import Site, site_of


def settle_scene(
    objects: list[SceneObject], T_world_object: np.ndarray, config: SceneConfig, table_z: float
) -> tuple[np.ndarray, list[int], list[tuple[str, str]], int]:
    """Settle ``objects`` from T_world_object (K, 4, 4) in a fresh world and remove those that
    leave the support; returns the settled poses (K', 4, 4), the kept indices (K',), the
    removed (id, reason) and the physics steps taken."""
    return settle_on_site(objects, T_world_object, config, site_of(config, table_z))


def settle_on_site(
    objects: list[SceneObject], T_world_object: np.ndarray, config: SceneConfig, site: Site
) -> tuple[np.ndarray, list[int], list[tuple[str, str]], int]:
    """:func:`settle_scene` on ``site``."""
    with World(_settings(config, site)) as world:
        bodies = [_body(world, o, T, config) for o, T in zip(objects, T_world_object, strict=True)]
        return _settle_and_remove(world, bodies, objects, config, site, 0)


def pile(
    objects: list[SceneObject],
    config: SceneConfig,
    site: Site,
    rng: np.random.Generator,
    spread: float = 0.0,
) -> tuple[np.ndarray, list[int], list[tuple[str, str]], int]:
    """Drop each object in a uniform rotation into walls around the region, settling after
    each; remove the walls and settle; as :func:`settle_scene`. Under a board the drop starts
    as high as the object's bounding sphere leaves room for. ``spread`` > 0 drops each from
    a uniform place within ±spread times the region's size of its centre (VGN's pile: 1/6,
    from U(1/3, 2/3) of the workspace); 0 from the centre."""
    with World(_settings(config, site)) as world:
        walls, bodies, steps = [world.add_box(w) for w in _walls(config, site)], [], 0
        for obj in objects:
            quaternion = rng.normal(size=4)  # a normal 4-vector's direction: uniform rotation
            T = np.eye(4)
            T[:3, :3] = trimesh.transformations.quaternion_matrix(quaternion)[:3, :3]
            height = min(config.drop_height, site.space - radius(obj))
            T[:3, 3] = (*site.centre, site.top + height)
            if spread > 0:
                T[:2, 3] += rng.uniform(-spread, spread, 2) * site.size
            bodies.append(_body(world, obj, T, config))
            steps += _settle(world, bodies, config)
        for wall in walls:
            world.remove(wall)
        return _settle_and_remove(world, bodies, objects, config, site, steps)


def _settle_and_remove(
    world: World,
    bodies: list[int],
    objects: list[SceneObject],
    config: SceneConfig,
    site: Site,
    steps: int,
) -> tuple[np.ndarray, list[int], list[tuple[str, str]], int]:
    """Settle, remove every body whose centre of mass left the support's footprint (SPEC §9:
    the face it stands on, not the region; "left_support", first), lies below the support's
    top ("below_support") or whose top reaches past the free space under the board above
    ("no_headroom"), and again until none is removed; ``steps`` taken before are added to the
    count. As :func:`settle_scene`."""
    low, high = site.footprint
    kept: list[int] = list(range(len(bodies)))
    removed: list[tuple[str, str]] = []
    while True:
        steps += _settle(world, [bodies[i] for i in kept], config)
        T = np.asarray([world.pose(bodies[i]) for i in kept]).reshape(-1, 4, 4)
        outside = np.any((T[:, :2, 3] < low) | (T[:, :2, 3] > high), axis=1)
        below = T[:, 2, 3] < site.top
        tall = np.array(
            [top_z(objects[i], t) - site.top > site.space for i, t in zip(kept, T, strict=True)],
            dtype=bool,
        )
        if not np.any(outside | below | tall):
            return T, kept, removed, steps
        for i, out, sunk, over in zip(list(kept), outside, below, tall, strict=True):
            if out or sunk or over:
                reason = "left_support" if out else ("below_support" if sunk else "no_headroom")
                removed.append((objects[i].object_id, reason))
                world.remove(bodies[i])
                kept.remove(i)


def _settle(world: World, bodies: list[int], config: SceneConfig) -> int:
    """Step until every body is at rest or ``config.max_settle_seconds`` pass; the steps."""
    limit = int(np.ceil(config.max_settle_seconds / config.time_step))
    for step in range(1, limit + 1):
        world.step()
        speeds = np.linalg.norm(world.velocities(bodies), axis=2)
        if np.all(speeds[:, 0] < config.rest_linear_speed) and np.all(
            speeds[:, 1] < config.rest_angular_speed
        ):
            return step
    return limit


def _settings(config: SceneConfig, site: Site) -> WorldSettings:
    """The scene config's step and solver; the site's boxes static, of ``support_friction``."""
    supports = tuple(
        StaticBox.between(low, high, config.support_friction) for low, high in site.boxes
    )
    return WorldSettings(config.time_step, config.solver_iterations, supports=supports)


def _walls(config: SceneConfig, site: Site) -> list[StaticBox]:
    """Four static boxes ``config.wall_height`` tall (at most the free space above) whose
    inner faces bound the region."""
    (cx, cy), (hx, hy) = site.centre, site.size / 2.0
    wall = config.wall_thickness
    t, hz = wall / 2.0, min(config.wall_height, site.space) / 2.0
    z = site.top + hz
    specs = [
        ((t, hy + wall, hz), (cx - hx - t, cy, z)),
        ((t, hy + wall, hz), (cx + hx + t, cy, z)),
        ((hx + wall, t, hz), (cx, cy - hy - t, z)),
        ((hx + wall, t, hz), (cx, cy + hy + t, z)),
    ]
    return [StaticBox(centre, half, config.support_friction) for half, centre in specs]


def _body(world: World, obj: SceneObject, T: np.ndarray, config: SceneConfig) -> int:
    mass = config.density * obj.volume
    body = world.add_convex(obj.pieces, mass, config.object_friction, pieces_text=obj.pieces_text)
    world.set_dynamics(body, collisionMargin=config.collision_margin)
    world.place(body, T)
    return body
