"""Compose a cluttered scene of annotated objects on the table, settled by physics (SPEC §9).

World frame as SPEC §0: the table top at ``z = table_z``, gravity along -z; the region is the
rectangle ``config.region_center ± config.region_size / 2`` of that top. Objects are their
exact convex pieces (:mod:`workers.collision`): python-fcl convexes for distances and
penetration, pybullet compounds for the settle, one fresh world (:mod:`workers.physics`)
per draw.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import fcl
import numpy as np
import trimesh

from gpnet_datagen.schemas.config import SceneConfig
from gpnet_datagen.schemas.errors import SceneError
from gpnet_datagen.workers.physics import StaticBox, World, WorldSettings, piece_hulls

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SceneObject:
    """What composing a scene needs of one annotated object.

    pieces : list of (n_c, 3) float64 convex piece vertices, object frame (origin = centre of
    mass). stable_poses : (P, 4, 4) float64 T_world_object resting on the table at world
    x = y = 0. probabilities : (P,) float64, most probable first. volume : m³.
    """

    object_id: str
    pieces: list[np.ndarray]
    stable_poses: np.ndarray
    probabilities: np.ndarray
    volume: float

    @cached_property
    def hulls(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Each piece's convex hull (:func:`workers.physics.piece_hulls`), made once."""
        return piece_hulls(self.pieces)


@dataclass(frozen=True)
class Composition:
    """A settled scene. T_world_object : (K, 4, 4) float64, the k-th object has instance k+1;
    ``removed`` pairs (object id, reason) with reason "no_placement", "left_support",
    "below_support" or "no_headroom"; ``requested`` objects were drawn, ``redraws`` draws
    rejected before."""

    mode: str
    requested: int
    object_ids: tuple[str, ...]
    T_world_object: np.ndarray
    removed: tuple[tuple[str, str], ...]
    redraws: int
    settle_steps: int


@dataclass(frozen=True)
class _Site:
    """Where a scene stands: the support's static boxes (B, 2, 3) world min/max corners, the
    top objects stand on (``top``), the region (``centre`` (2,), ``size`` (2,)), the height
    an object's top may reach above ``top`` (``space``, inf when open above), the height
    ``rest`` the objects' stable poses rest on, and the ``footprint`` (2, 2) world x, y min /
    max corners of the face they stand on (the table's top, the unit's board)."""

    boxes: np.ndarray
    top: float
    centre: np.ndarray
    size: np.ndarray
    space: float
    rest: float
    footprint: np.ndarray

    def lift(self, z: float) -> float:
        """A resting height ``z`` of the stable poses moved onto this site's top."""
        return z if self.top == self.rest else z - self.rest + self.top


def site_of(
    config: SceneConfig,
    table_z: float,
    support: Any = None,
    margin: float = 0.0,
    table_size: tuple[float, float] = (2.0, 2.0),
) -> _Site:
    """The open table of ``table_size`` (x, y) at ``table_z`` (``support`` None), 0.1 m thick,
    its region centred on
    ``config.region_center``; or a furniture unit (:class:`workers.furniture.Unit`: its boxes,
    surface and region, centred on world x = y = 0), objects keeping ``margin`` below the
    board above."""
    if support is None:
        centre = np.asarray(config.region_center, dtype=np.float64)
        hx, hy = table_size[0] / 2.0, table_size[1] / 2.0
        table = np.array([[[-hx, -hy, table_z - 0.1], [hx, hy, table_z]]])
        size = np.asarray(config.region_size)
        return _Site(table, table_z, centre, size, np.inf, table_z, table[0, :, :2])
    boxes = np.asarray(support.boxes, dtype=np.float64)
    top = float(support.surface_z)
    return _Site(
        boxes=boxes,
        top=top,
        centre=np.zeros(2),
        size=np.minimum(np.asarray(support.region_size), np.asarray(config.region_size)),
        space=float(support.headroom) - margin,
        rest=table_z,
        footprint=_standing_face(boxes, top),
    )


def _standing_face(boxes: np.ndarray, top: float) -> np.ndarray:
    """(2, 2) x, y min / max corners of the box of ``boxes`` (B, 2, 3) whose top is ``top``
    under the region's centre (world x = y = 0): the board a unit's objects stand on."""
    under = (
        np.isclose(boxes[:, 1, 2], top, atol=1e-9)
        & np.all(boxes[:, 0, :2] <= 0.0, axis=1)
        & np.all(boxes[:, 1, :2] >= 0.0, axis=1)
    )
    if not under.any():
        raise ValueError(f"no box of the unit has its top at {top} m under the region's centre")
    return boxes[int(np.argmax(under)), :, :2]


def draw_mode(config: SceneConfig, rng: np.random.Generator) -> str:
    """``config.mode``, or for "mixed" "arranged" or "piled" with equal odds."""
    if config.mode != "mixed":
        return config.mode
    return ("arranged", "piled")[int(rng.integers(2))]


def draw_count(mode: str, config: SceneConfig, rng: np.random.Generator) -> int:
    """Objects to draw: arranged uniform in [low, high]; piled min(Poisson(mean) + 1, max)."""
    if mode == "arranged":
        low, high = config.arranged_objects
        return int(rng.integers(low, high + 1))
    return min(int(rng.poisson(config.piled_mean)) + 1, config.piled_max)


def compose_scene(
    object_ids: Sequence[str],
    load: Callable[[str], SceneObject],
    config: SceneConfig,
    table_z: float,
    rng: np.random.Generator,
    support: Any = None,
    headroom: float = 0.0,
    table_size: tuple[float, float] = (2.0, 2.0),
) -> Composition:
    """Draw, place and settle a scene; redraw (same mode) while too few objects stay or two
    interpenetrate by more than ``config.max_penetration``; raise :class:`SceneError` after
    ``config.max_redraws`` redraws. ``table_z`` is the height the objects' stable poses rest
    on; ``support`` a furniture unit to stand them on instead of the table (SPEC §10), their
    tops ``headroom`` below the board above."""
    site = site_of(config, table_z, support, headroom, table_size)
    mode = draw_mode(config, rng)
    reason = "too_few_objects"
    for redraws in range(config.max_redraws + 1):
        count = draw_count(mode, config, rng)
        ids = [object_ids[int(i)] for i in rng.integers(len(object_ids), size=count)]
        objects = [load(i) for i in ids]
        T, kept, removed, steps = _draw(mode, objects, config, site, rng)
        log.debug("scene draw %d: %s, %d of %d objects stay", redraws, mode, len(kept), count)
        if len(kept) < config.min_objects(mode):
            reason = "too_few_objects"
            continue
        placed = [objects[i] for i in kept]
        depth = penetration_depths(placed, T)
        into = support_penetration(placed, T, site.boxes)  # SPEC §9: the support is a body too
        if max(depth.max(initial=0.0), into.max(initial=0.0)) > config.max_penetration:
            reason = "interpenetrating"
            continue
        return Composition(
            mode=mode,
            requested=count,
            object_ids=tuple(objects[i].object_id for i in kept),
            T_world_object=T,
            removed=tuple(removed),
            redraws=redraws,
            settle_steps=steps,
        )
    raise SceneError(
        f"no {mode} scene kept {config.min_objects(mode)} or more objects on the support without "
        f"overlap in {config.max_redraws + 1} draws; widen scenes.region_size or raise "
        "scenes.max_redraws",
        reason=reason,
    )


def _draw(
    mode: str,
    objects: list[SceneObject],
    config: SceneConfig,
    site: _Site,
    rng: np.random.Generator,
) -> tuple[np.ndarray, list[int], list[tuple[str, str]], int]:
    """Place (arranged) or drop (piled) ``objects`` and settle them; as :func:`settle_scene`,
    the objects never placed first among the removed."""
    if mode == "piled":
        return _pile(objects, config, site, rng)
    T, placed = _place(objects, config, site, rng)
    skipped = [(o.object_id, "no_placement") for k, o in enumerate(objects) if k not in placed]
    T, kept, removed, steps = _settle_site([objects[k] for k in placed], T, config, site)
    return T, [placed[k] for k in kept], skipped + removed, steps


def place_arranged(
    objects: list[SceneObject], config: SceneConfig, table_z: float, rng: np.random.Generator
) -> tuple[np.ndarray, list[int]]:
    """:func:`_place` on the open table at ``table_z``."""
    return _place(objects, config, site_of(config, table_z), rng)


def _place(
    objects: list[SceneObject], config: SceneConfig, site: _Site, rng: np.random.Generator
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
    placed: list[int] = []
    shapes: list[list[fcl.CollisionObject]] = []
    tries = 0
    for k, obj in enumerate(objects):
        probability = obj.probabilities / obj.probabilities.sum()
        pieces = _fcl(obj)
        for _ in range(min(config.max_object_tries, config.max_tries - tries)):
            tries += 1
            stable = obj.stable_poses[rng.choice(len(probability), p=probability)]
            T = np.eye(4)
            yaw = trimesh.transformations.rotation_matrix(rng.uniform(0.0, 2.0 * np.pi), (0, 0, 1))
            T[:3, :3] = yaw[:3, :3] @ stable[:3, :3]
            T[:2, 3] = rng.uniform(low, high)
            T[2, 3] = site.lift(stable[2, 3]) + config.lift
            if _top(obj, T) - config.lift - site.top > site.space:  # as it will rest
                continue
            near = _near([obj, *(objects[i] for i in placed)], np.asarray([T, *poses]))
            candidates = [shapes[j] for j in np.flatnonzero(near[0, 1:] < config.clearance)]
            if _min_distance(pieces, T, candidates) >= config.clearance:
                poses.append(T)
                placed.append(k)
                shapes.append(pieces)
                break
    return np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4), placed


def settle_scene(
    objects: list[SceneObject], T_world_object: np.ndarray, config: SceneConfig, table_z: float
) -> tuple[np.ndarray, list[int], list[tuple[str, str]], int]:
    """Settle ``objects`` from T_world_object (K, 4, 4) in a fresh world and remove those that
    leave the region; returns the settled poses (K', 4, 4), the kept indices (K',), the
    removed (id, reason) and the physics steps taken."""
    return _settle_site(objects, T_world_object, config, site_of(config, table_z))


def _settle_site(
    objects: list[SceneObject], T_world_object: np.ndarray, config: SceneConfig, site: _Site
) -> tuple[np.ndarray, list[int], list[tuple[str, str]], int]:
    """:func:`settle_scene` on ``site``."""
    with World(_settings(config, site)) as world:
        bodies = [_body(world, o, T, config) for o, T in zip(objects, T_world_object, strict=True)]
        return _settle_and_remove(world, bodies, objects, config, site, 0)


def penetration_depths(objects: list[SceneObject], T_world_object: np.ndarray) -> np.ndarray:
    """(K, K) float64 largest interpenetration depth, metres, between each pair of objects at
    T_world_object (K, 4, 4): python-fcl contacts between their convex pieces; 0 on the
    diagonal and for separated pairs."""
    depth = np.zeros((len(objects), len(objects)))
    near = np.triu(_near(objects, T_world_object) < 0.0, 1)
    shapes = [_fcl(o, T) for o, T in zip(objects, T_world_object, strict=True)]
    for a, b in zip(*np.nonzero(near), strict=True):
        depth[a, b] = depth[b, a] = _deepest(shapes[a], shapes[b])
    return depth


def _deepest(a: list[fcl.CollisionObject], b: list[fcl.CollisionObject]) -> float:
    """The largest penetration depth, m, of python-fcl contacts (up to 16 a pair) between
    any shape of ``a`` and any of ``b``; 0 where none touch."""
    request = fcl.CollisionRequest(num_max_contacts=16, enable_contact=True)
    deepest = 0.0
    for pa in a:
        for pb in b:
            result = fcl.CollisionResult()
            if fcl.collide(pa, pb, request, result):
                deepest = max(deepest, *(c.penetration_depth for c in result.contacts))
    return deepest


def support_penetration(
    objects: list[SceneObject], T_world_object: np.ndarray, boxes: np.ndarray
) -> np.ndarray:
    """(K,) float64 largest interpenetration depth, metres, of each object at T_world_object
    (K, 4, 4) into the support's static boxes (B, 2, 3) world min/max corners (a unit's panel
    or board, the table): python-fcl contacts between its convex pieces and each box whose
    bounds its bounding sphere reaches; 0 where none."""
    depth = np.zeros(len(objects))
    if not len(boxes) or not objects:
        return depth
    low, high = boxes[:, 0], boxes[:, 1]
    centres = T_world_object[:, :3, 3]
    outside = np.maximum(
        np.maximum(low[None] - centres[:, None], 0.0), centres[:, None] - high[None]
    )
    # the bounding sphere's distance to each box (K, B): a lower bound on the object's
    gap = np.linalg.norm(outside, axis=2) - _radii(objects)[:, None]
    solids = [
        fcl.CollisionObject(fcl.Box(*(b - a)), fcl.Transform(np.eye(3), (a + b) / 2.0))
        for a, b in zip(low, high, strict=True)
    ]
    for k in np.flatnonzero((gap < 0.0).any(axis=1)):
        near = [solids[j] for j in np.flatnonzero(gap[k] < 0.0)]
        depth[k] = _deepest(_fcl(objects[k], T_world_object[k]), near)
    return depth


def _pile(
    objects: list[SceneObject], config: SceneConfig, site: _Site, rng: np.random.Generator
) -> tuple[np.ndarray, list[int], list[tuple[str, str]], int]:
    """Drop each object in a uniform rotation into walls around the region, settling after
    each; remove the walls and settle; as :func:`settle_scene`. Under a board the drop starts
    as high as the object's bounding sphere leaves room for."""
    with World(_settings(config, site)) as world:
        walls, bodies, steps = [world.add_box(w) for w in _walls(config, site)], [], 0
        for obj in objects:
            quaternion = rng.normal(size=4)  # a normal 4-vector's direction: uniform rotation
            T = np.eye(4)
            T[:3, :3] = trimesh.transformations.quaternion_matrix(quaternion)[:3, :3]
            height = min(config.drop_height, site.space - _radius(obj))
            T[:3, 3] = (*site.centre, site.top + height)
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
    site: _Site,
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
            [_top(objects[i], t) - site.top > site.space for i, t in zip(kept, T, strict=True)],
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


def _settings(config: SceneConfig, site: _Site) -> WorldSettings:
    """The scene config's step and solver; the site's boxes static, of ``support_friction``."""
    supports = tuple(
        StaticBox.between(low, high, config.support_friction) for low, high in site.boxes
    )
    return WorldSettings(config.time_step, config.solver_iterations, supports=supports)


def _walls(config: SceneConfig, site: _Site) -> list[StaticBox]:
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
    body = world.add_convex(obj.pieces, mass, config.object_friction, hulls=obj.hulls)
    world.set_dynamics(body, collisionMargin=config.collision_margin)
    world.place(body, T)
    return body


def _top(obj: SceneObject, T: np.ndarray) -> float:
    """World z of the object's highest point at T_world_object (4, 4)."""
    return max(float((piece @ T[2, :3]).max()) for piece in obj.pieces) + float(T[2, 3])


def _radius(obj: SceneObject) -> float:
    """Radius of the object's bounding sphere about its centre of mass, m."""
    return max(float(np.linalg.norm(piece, axis=1).max()) for piece in obj.pieces)


def _near(objects: list[SceneObject], T_world_object: np.ndarray) -> np.ndarray:
    """(K, K) float64 gap between the objects' bounding spheres about their centres of mass at
    T_world_object (K, 4, 4), m: a lower bound on their distance."""
    centres = T_world_object[:, :3, 3]
    radii = _radii(objects)
    return np.linalg.norm(centres[:, None] - centres[None], axis=2) - radii[:, None] - radii


def _radii(objects: list[SceneObject]) -> np.ndarray:
    """(K,) radius, m, of each object's bounding sphere about its centre of mass."""
    return np.array([max(np.linalg.norm(c, axis=1).max() for c in o.pieces) for o in objects])


def _fcl(obj: SceneObject, T: np.ndarray | None = None) -> list[fcl.CollisionObject]:
    """The object's convex pieces as python-fcl convexes, at T_world_object (4, 4) if given."""
    shapes = []
    for vertices, triangles in obj.hulls:
        faces = np.column_stack([np.full(len(triangles), 3), triangles]).ravel()
        convex = fcl.Convex(vertices, len(triangles), faces)
        shapes.append(fcl.CollisionObject(convex, _transform(np.eye(4) if T is None else T)))
    return shapes


def _transform(T: np.ndarray) -> fcl.Transform:
    return fcl.Transform(T[:3, :3], T[:3, 3])


def _min_distance(
    pieces: list[fcl.CollisionObject], T: np.ndarray, others: list[list[fcl.CollisionObject]]
) -> float:
    """Smallest python-fcl distance, m, from ``pieces`` moved to T (4, 4) to every piece of
    ``others`` (placed); inf when there are none, negative when they intersect."""
    for piece in pieces:
        piece.setTransform(_transform(T))
    request, closest = fcl.DistanceRequest(), np.inf
    for a in pieces:
        for b in (b for other in others for b in other):
            closest = min(closest, fcl.distance(a, b, request, fcl.DistanceResult()))
    return closest
