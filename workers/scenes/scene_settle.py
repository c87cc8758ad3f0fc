"""The settle of a scene's objects on its site, and the removal of those that leave it
(SPEC §9, §10).

World frame as SPEC §0. Each object is a rigid compound of its body's convex pieces (its
hull, or its exact pieces: :mod:`workers.scenes.scene_objects`), with the solid mesh's mass, centre
of mass and inertia where the mesh is known (SPEC §2a, §11a), in a world of
:mod:`workers.physics.physics`
built from the scene config's step and solver, the site's boxes its static supports; every draw
gets a fresh world, since removed bodies leak. A settle steps until every object is at rest or
the time runs out. Where asked, the settle also hands back the contact points Bullet keeps in
the resting scene (:class:`Contacts`), for the certificate of
:mod:`workers.scenes.contact_certificate`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh

from gpnet_datagen.schemas.config import SceneConfig
from gpnet_datagen.workers.physics.physics import StaticBox, World, WorldSettings
from gpnet_datagen.workers.scenes.scene_objects import SceneObject, radius, top_z
from gpnet_datagen.workers.scenes.site import Site, site_of


@dataclass(frozen=True)
class Contacts:
    """Bullet's contact points of a resting scene, world frame, metres.

    pairs : (n, 2) int64 the two bodies of each point: the index of an object among the kept
    ones (scene order), or -1 for the support. on_a, on_b : (n, 3) float64 the point on each
    body's surface. distance : (n,) float64 their signed distance (negative: overlap)."""

    pairs: np.ndarray
    on_a: np.ndarray
    on_b: np.ndarray
    distance: np.ndarray

    @classmethod
    def none(cls) -> Contacts:
        return cls(np.zeros((0, 2), np.int64), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))


def settle_scene(
    objects: list[SceneObject], T_world_object: np.ndarray, config: SceneConfig, table_z: float
) -> tuple[np.ndarray, list[int], list[tuple[str, str]], int]:
    """Settle ``objects`` from T_world_object (K, 4, 4) in a fresh world and remove those that
    leave the support; returns the settled poses (K', 4, 4), the kept indices (K',), the
    removed (id, reason) and the physics steps taken."""
    return settle_on_site(objects, T_world_object, config, site_of(config, table_z))


def settle_on_site(
    objects: list[SceneObject],
    T_world_object: np.ndarray,
    config: SceneConfig,
    site: Site,
    contacts: list[Contacts] | None = None,
) -> tuple[np.ndarray, list[int], list[tuple[str, str]], int]:
    """:func:`settle_scene` on ``site``; the resting scene's :class:`Contacts` appended to
    ``contacts`` where given."""
    with World(_settings(config, site)) as world:
        bodies = [_body(world, o, T, config) for o, T in zip(objects, T_world_object, strict=True)]
        return _settle_and_remove(world, bodies, objects, config, site, 0, contacts)


def settle_held(
    objects: list[SceneObject],
    T_world_object: np.ndarray,
    held: np.ndarray,
    config: SceneConfig,
    site: Site,
    contacts: list[Contacts] | None = None,
    still: np.ndarray | None = None,
) -> tuple[np.ndarray, list[int], list[tuple[str, str]], int]:
    """Settle again from a resting scene, ``objects`` at T_world_object (K, 4, 4), with those
    ``held`` (K,) bool as static bodies of their exact triangle meshes where they rest, the
    others as their bodies from there, still (SPEC §11a): what lay on a bridging face of a held
    object's hull settles onto its real surface. Those ``still`` (K,) bool (optional: at rest
    on proven contacts, touching nothing that moves) stay where they rest as static bodies of
    their own. As :func:`settle_on_site` (a held or still object is never removed: it stays
    where it rested, its pose the one given)."""
    held = np.asarray(held, bool)
    fixed = held if still is None else held | np.asarray(still, bool)
    with World(_settings(config, site)) as world:
        bodies = [
            _held(world, obj, T, config) if hold else _body(world, obj, T, config, static=stay)
            for obj, T, hold, stay in zip(objects, T_world_object, held, fixed, strict=True)
        ]
        T_out, kept, removed, steps = _settle_and_remove(
            world, bodies, objects, config, site, 0, contacts, moving=~fixed
        )
    for j, k in enumerate(kept):  # a fixed body's pose as it rested, not read back from Bullet
        if fixed[k]:
            T_out[j] = T_world_object[k]
    return T_out, kept, removed, steps


def pile(
    objects: list[SceneObject],
    config: SceneConfig,
    site: Site,
    rng: np.random.Generator,
    contacts: list[Contacts] | None = None,
    spread: float = 0.0,
) -> tuple[np.ndarray, list[int], list[tuple[str, str]], int]:
    """Drop each object in a uniform rotation into walls around the region, settling after
    each; remove the walls and settle; as :func:`settle_on_site`, the resting contacts
    appended to ``contacts``. Under a board the drop starts as high as the object's bounding
    sphere leaves room for. ``spread`` > 0 drops each from a uniform place within ±spread
    times the region's size of its centre (VGN's pile: 1/6, from U(1/3, 2/3) of the
    workspace); 0 from the centre."""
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
        return _settle_and_remove(world, bodies, objects, config, site, steps, contacts)


def _settle_and_remove(
    world: World,
    bodies: list[int],
    objects: list[SceneObject],
    config: SceneConfig,
    site: Site,
    steps: int,
    contacts: list[Contacts] | None = None,
    moving: np.ndarray | None = None,
) -> tuple[np.ndarray, list[int], list[tuple[str, str]], int]:
    """Settle, remove every body whose centre of mass left the support's footprint (SPEC §9:
    the face it stands on, not the region; "left_support", first), lies below the support's
    top ("below_support") or whose top reaches past the free space under the board above
    ("no_headroom"), and again until none is removed; ``steps`` taken before are added to the
    count. As :func:`settle_scene`. ``moving`` (K,) bool the bodies that can move (default
    all); a static one is at rest and stays."""
    low, high = site.footprint
    kept: list[int] = list(range(len(bodies)))
    removed: list[tuple[str, str]] = []
    moves = np.ones(len(bodies), bool) if moving is None else np.asarray(moving, bool)
    while True:
        steps += _settle(world, [bodies[i] for i in kept if moves[i]], config)
        T = np.asarray(
            [
                _pose(world, bodies[i], objects[i]) if moves[i] else world.pose(bodies[i])
                for i in kept
            ]
        ).reshape(-1, 4, 4)
        outside = np.any((T[:, :2, 3] < low) | (T[:, :2, 3] > high), axis=1)
        below = T[:, 2, 3] < site.top
        tall = np.array(
            [top_z(objects[i], t) - site.top > site.space for i, t in zip(kept, T, strict=True)],
            dtype=bool,
        )
        if not np.any(outside | below | tall):
            if contacts is not None:
                contacts.append(_contacts(world, [bodies[i] for i in kept]))
            return T, kept, removed, steps
        for i, out, sunk, over in zip(list(kept), outside, below, tall, strict=True):
            if out or sunk or over:
                reason = "left_support" if out else ("below_support" if sunk else "no_headroom")
                removed.append((objects[i].object_id, reason))
                world.remove(bodies[i])
                kept.remove(i)


def _settle(world: World, bodies: list[int], config: SceneConfig) -> int:
    """Step until every body is at rest or ``config.max_settle_seconds`` pass; the steps.

    At rest: every body's linear speed below ``config.rest_linear_speed`` and its angular
    speed below ``config.rest_angular_speed`` (SPEC §9). After each step the body that moved
    at the step before is asked first and the test stops at the first body still moving:
    a pile of seven mostly waits on one, so one pybullet call a step instead of seven and no
    array (the same speeds, √(x² + y² + z²) in numpy's order, so the same step count)."""
    if not bodies:
        return 0
    limit = int(np.ceil(config.max_settle_seconds / config.time_step))
    order = list(bodies)
    for step in range(1, limit + 1):
        world.step()
        moving = _moving(world, order, config.rest_linear_speed, config.rest_angular_speed)
        if moving < 0:
            return step
        if moving:
            order.insert(0, order.pop(moving))
    return limit


def _moving(world: World, bodies: list[int], linear: float, angular: float) -> int:
    """The place in ``bodies`` of the first one not at rest (its linear speed, m/s, not below
    ``linear`` or its angular speed, rad/s, not below ``angular``); -1 where all rest."""
    velocity, c = world.p.getBaseVelocity, world.client
    for k, body in enumerate(bodies):
        (vx, vy, vz), (wx, wy, wz) = velocity(body, physicsClientId=c)
        if not (
            math.sqrt(vx * vx + vy * vy + vz * vz) < linear
            and math.sqrt(wx * wx + wy * wy + wz * wz) < angular
        ):
            return k
    return -1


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


def _contacts(world: World, bodies: list[int]) -> Contacts:
    """Every contact point Bullet keeps in ``world``, its bodies named as :class:`Contacts`."""
    points = world.p.getContactPoints(physicsClientId=world.client)
    if not points:
        return Contacts.none()
    index = {b: k for k, b in enumerate(bodies)}
    pairs = np.array([(index.get(c[1], -1), index.get(c[2], -1)) for c in points], np.int64)
    on_a = np.array([c[5] for c in points], np.float64).reshape(-1, 3)
    on_b = np.array([c[6] for c in points], np.float64).reshape(-1, 3)
    distance = np.array([c[8] for c in points], np.float64)
    return Contacts(pairs, on_a, on_b, distance)


def _rotation(obj: SceneObject) -> np.ndarray:
    """T_object_body (4, 4): the body's frame (principal, :attr:`SceneObject.body_pieces`)."""
    T = np.eye(4)
    if obj.principal is not None:
        T[:3, :3] = obj.principal[0]
    return T


def _pose(world: World, body: int, obj: SceneObject) -> np.ndarray:
    """T_world_object (4, 4) of ``obj``'s ``body``."""
    return world.pose(body) @ _rotation(obj).T


def _held(world: World, obj: SceneObject, T: np.ndarray, config: SceneConfig) -> int:
    """``obj`` held still at T_world_object (4, 4) as a static body of its exact mesh."""
    return world.add_static_mesh(
        obj.mesh.vertices,
        obj.mesh.faces,
        config.object_friction,
        T,
        collisionMargin=config.collision_margin,
    )


def _body(
    world: World, obj: SceneObject, T: np.ndarray, config: SceneConfig, static: bool = False
) -> int:
    """``obj``'s body at T_world_object (4, 4): of mass density × volume, and the solid's own
    inertia (principal moments, its frame the principal one) where the mesh is known; of no
    mass (static) where ``static``."""
    mass = 0.0 if static else config.density * obj.volume
    dynamics = {"collisionMargin": config.collision_margin}
    if obj.principal is not None and not static:
        dynamics["localInertiaDiagonal"] = (obj.principal[1] * mass).tolist()
    body = world.add_convex(
        obj.body_pieces, mass, config.object_friction, pieces_text=obj.body_text, **dynamics
    )
    world.place(body, T @ _rotation(obj))
    return body
