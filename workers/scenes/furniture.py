"""Furniture units as supports (SPEC §10): desks, sideboards, shelves and cabinets as boxes, and
the robot-head viewpoints in front of them.

World frame of a unit: the floor is z = 0, the unit's front faces +x and the support region of
its chosen surface is centred on world x = y = 0. Boxes are ``(B, 2, 3)`` float64 arrays of
min and max corners in that frame, metres. Every draw takes an explicit generator; the same
generator state gives the same unit and the same viewpoints.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gpnet_datagen.schemas.config import CameraConfig, FurnitureConfig
from gpnet_datagen.schemas.errors import SceneError

UNIT_KINDS = ("desk", "sideboard", "shelf", "cabinet")
# The open table's box, as workers/scenes/site.py builds it for the settle: 0.1 m below its top.
_TABLE_THICKNESS = 0.1
# The line of sight ends this far above the surface, so the surface's own box does not block it.
_SIGHT_EPSILON = 1e-3


@dataclass(frozen=True)
class Unit:
    """A support built from axis-aligned boxes (SPEC §10).

    kind : "table", "desk", "sideboard", "shelf" or "cabinet".
    boxes : (B, 2, 3) float64, min and max corners, world frame, metres.
    surface_z : height of the face objects stand on (the top, or the chosen board's top), m.
    region_size : (x, y) extents of the support region, centred on world x = y = 0: the surface
        eroded on every side, cut to at most the scenes' region size, m.
    headroom : from ``surface_z`` to the underside of the board or panel above; ``math.inf``
        when the surface is open above, m.
    front_x : world x of the unit's front plane; the open side faces +x, m.
    params : every drawn number (dimensions in m; counts and the board index as floats).
    region_center : (x, y) of the region, m: the origin for a unit, the scenes' region centre
        for the open table.
    """

    kind: str
    boxes: np.ndarray
    surface_z: float
    region_size: tuple[float, float]
    headroom: float
    front_x: float
    params: dict[str, float]
    region_center: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class HeadView:
    """Where a head camera stands and what it looks at, world frame: ``position`` (3,),
    ``target`` (3,) on the surface plane, ``azimuth`` (rad) of the position about the target,
    the angle that keeps the image x-axis horizontal (``render.cameras.look_at_pose``)."""

    position: np.ndarray
    target: np.ndarray
    azimuth: float


def open_table(
    top_z: float, region_center: tuple[float, float], region_size: tuple[float, float]
) -> Unit:
    """The open table of SPEC §5 as a support: no boxes (its top is a plane drawn in closed
    form, for the renderer and the hinge alike; physics gives it a slab of its own), open
    above, its region at ``region_center`` (x, y)."""
    return Unit("table", np.zeros((0, 2, 3)), float(top_z), region_size, math.inf, math.inf, {},
                region_center)  # fmt: skip


def draw_kind(config: FurnitureConfig, rng: np.random.Generator) -> str:
    """``config.support``; for "mixed" one of the four units with equal odds."""
    if config.support != "mixed":
        return config.support
    return UNIT_KINDS[int(rng.integers(len(UNIT_KINDS)))]


def draw_unit(
    kind: str,
    config: FurnitureConfig,
    region_size: tuple[float, float],
    erosion: float,
    rng: np.random.Generator,
    *,
    cameras: CameraConfig,
) -> Unit:
    """One unit of ``kind`` (desk, sideboard, shelf or cabinet) with SPEC §10's dimensions.

    Shelves and cabinets put the objects on one board drawn uniformly among those that a head
    camera sees (``visible_boards``, which needs ``cameras`` for the distance bounds). Raises
    ``SceneError`` (a ValueError) when the surface is too small for the erosion or no board
    is visible.
    """
    if kind == "desk":
        boxes, top, footprint, params = _desk(config, rng)
        return _unit(kind, boxes, top, math.inf, footprint, region_size, erosion, params)
    if kind == "sideboard":
        boxes, top, footprint, params = _sideboard(config, rng)
        return _unit(kind, boxes, top, math.inf, footprint, region_size, erosion, params)
    if kind not in ("shelf", "cabinet"):
        raise SceneError(f"unknown furniture kind {kind!r}; use one of {UNIT_KINDS}")
    boxes, tops, undersides, footprint, params = _shelf(config, rng, cabinet=kind == "cabinet")
    visible = visible_boards(boxes, tops, config, cameras, rng)
    if not visible.any():
        raise SceneError(
            f"no board of this {kind} is seen by more than {config.board_visible_fraction:.0%} "
            f"of {config.camera_tries} head cameras; widen furniture.camera_height or lower "
            "furniture.board_visible_fraction",
            reason="no_visible_board",
        )
    board = int(rng.choice(np.flatnonzero(visible)))
    params = params | {"board": float(board), "visible_boards": float(visible.sum())}
    headroom = float(undersides[board] - tops[board])
    return _unit(kind, boxes, tops[board], headroom, footprint, region_size, erosion, params)


def visible_boards(
    boxes: np.ndarray,
    tops: np.ndarray,
    config: FurnitureConfig,
    cameras: CameraConfig,
    rng: np.random.Generator,
) -> np.ndarray:
    """(k,) bool: which boards, topped at ``tops`` (k,) with their region centres at x = y = 0,
    a head camera sees.

    Decided by sampling, not in closed form: of ``config.camera_tries`` head positions drawn
    within SPEC §10's bounds (the draws of ``head_view``), more than
    ``config.board_visible_fraction`` must lie outside the unit with a clear segment to the
    board's region centre (with 0: at least one). A board seen from a sliver of positions is
    left out because ``head_view`` would then fail too often for a scene's views. Each board
    takes the same number of draws, so the generator advances the same way whatever the
    outcome.
    """
    fractions = [
        _candidates(boxes, float(top), None, config, cameras, rng)[1].mean()
        for top in np.asarray(tops, dtype=np.float64)
    ]
    return np.asarray(fractions) > config.board_visible_fraction


def head_view(
    unit: Unit,
    config: FurnitureConfig,
    cameras: CameraConfig,
    lookat_offset: float,
    rng: np.random.Generator,
) -> HeadView:
    """A robot head in front of ``unit`` (SPEC §10 Cameras).

    Height above the floor U(camera_height), azimuth within ±camera_azimuth_deg of +x, 3D
    distance to the region centre (0, 0, surface_z) U(distance_min, distance_max); the target
    lies within ±``lookat_offset`` of that centre in x and y, on the surface plane. Positions
    inside a box or the unit's bounds, or whose segment to the region centre meets a box, are
    redrawn; for desks and tables the §6 polar bounds hold too. ``config.camera_tries``
    positions are drawn in one batch and the first valid one is used; raises ``SceneError``
    (a ValueError) when none is.
    """
    polar = None
    if unit.kind in ("table", "desk"):
        polar = (np.radians(cameras.polar_min_deg), np.radians(cameras.polar_max_deg))
    positions, valid, _ = _candidates(unit.boxes, unit.surface_z, polar, config, cameras, rng)
    if not valid.any():
        raise SceneError(
            f"no head camera of {config.camera_tries} draws sees the {unit.kind}'s region "
            f"centre at z = {unit.surface_z:.3f} m unblocked; raise furniture.camera_tries or "
            "widen furniture.camera_height",
            reason="no_head_camera",
        )
    position = positions[int(np.argmax(valid))]
    offset = rng.uniform(-lookat_offset, lookat_offset, 2)
    target = np.array([offset[0], offset[1], unit.surface_z])
    # The azimuth about the target, not the region centre: only then is the image x-axis that
    # look_at_pose builds perpendicular to the optical axis and horizontal.
    azimuth = math.atan2(position[1] - target[1], position[0] - target[0])
    return HeadView(position, target, azimuth)


def inside_boxes(points: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(n,) bool: which of ``points`` (n, 3) lie in some box of ``boxes`` (B, 2, 3), faces
    included."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 1, 3)
    boxes = np.asarray(boxes, dtype=np.float64).reshape(1, -1, 2, 3)
    inside = (points >= boxes[:, :, 0]) & (points <= boxes[:, :, 1])
    return inside.all(axis=2).any(axis=1)


def segment_hits_boxes(start: np.ndarray, ends: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """(n,) bool: which segments from ``start`` (3,) to ``ends`` (n, 3) meet some box of
    ``boxes`` (B, 2, 3), touching included (slab test, vectorised over segments and boxes)."""
    start = np.asarray(start, dtype=np.float64).reshape(1, 1, 3)
    delta = np.asarray(ends, dtype=np.float64).reshape(-1, 1, 3) - start
    boxes = np.asarray(boxes, dtype=np.float64).reshape(1, -1, 2, 3)
    low, high = boxes[:, :, 0] - start, boxes[:, :, 1] - start
    parallel = delta == 0.0
    safe = np.where(parallel, 1.0, delta)
    t1, t2 = low / safe, high / safe
    # A segment parallel to a slab spans all t when it starts inside the slab, none otherwise.
    within = (low <= 0.0) & (high >= 0.0)
    t_in = np.where(parallel, np.where(within, -np.inf, np.inf), np.minimum(t1, t2))
    t_out = np.where(parallel, np.where(within, np.inf, -np.inf), np.maximum(t1, t2))
    enter, leave = t_in.max(axis=2), t_out.min(axis=2)
    hits = (enter <= leave) & (leave >= 0.0) & (enter <= 1.0)
    return hits.any(axis=1)


def _candidates(
    boxes: np.ndarray,
    surface_z: float,
    polar: tuple[float, float] | None,
    config: FurnitureConfig,
    cameras: CameraConfig,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``config.camera_tries`` head positions (n, 3), their validity (n,) bool and azimuths
    (n,) rad, around the region centre (0, 0, surface_z)."""
    n = config.camera_tries
    height = rng.uniform(*config.camera_height, n)
    limit = np.radians(config.camera_azimuth_deg)
    azimuth = rng.uniform(-limit, limit, n)
    distance = rng.uniform(cameras.distance_min, cameras.distance_max, n)
    rise = height - surface_z
    reach = np.abs(rise) <= distance
    horizontal = np.sqrt(np.where(reach, distance**2 - rise**2, 0.0))
    positions = np.stack([horizontal * np.cos(azimuth), horizontal * np.sin(azimuth), height], 1)
    valid = reach.copy()
    if polar is not None:
        angle = np.arccos(np.clip(rise / distance, -1.0, 1.0))
        valid &= (angle >= polar[0]) & (angle <= polar[1])
    if len(boxes):
        bounds = np.stack([boxes[:, 0].min(axis=0), boxes[:, 1].max(axis=0)])[None]
        valid &= ~inside_boxes(positions, boxes) & ~inside_boxes(positions, bounds)
        centre = np.array([0.0, 0.0, surface_z + _SIGHT_EPSILON])
        valid &= ~segment_hits_boxes(centre, positions, boxes)
    return positions, valid, azimuth


def _unit(
    kind: str,
    boxes: np.ndarray,
    surface_z: float,
    headroom: float,
    footprint: tuple[float, float],
    region_size: tuple[float, float],
    erosion: float,
    params: dict[str, float],
) -> Unit:
    """The unit with its region: ``footprint`` (x, y) of the surface, eroded and cut."""
    eroded = np.asarray(footprint) - 2.0 * erosion
    if (eroded <= 0.0).any():
        raise SceneError(
            f"the {kind}'s surface {footprint[0]:.3f} x {footprint[1]:.3f} m leaves no region "
            f"after an erosion of {erosion:.3f} m; lower scenes.erosion",
            reason="no_region",
        )
    region = np.minimum(eroded, np.asarray(region_size, dtype=np.float64))
    front = float(boxes[:, 1, 0].max())
    size = (float(region[0]), float(region[1]))
    return Unit(kind, boxes, float(surface_z), size, headroom, front, params)


def _box(low, high) -> np.ndarray:
    return np.array([low, high], dtype=np.float64)


def _desk(config: FurnitureConfig, rng: np.random.Generator):
    """A top over four legs of square section, flush with the top's corners."""
    mean, sigma = config.desk_height_mean, config.desk_height_sigma
    height = float(np.clip(rng.normal(mean, sigma), *config.desk_height_range))
    depth = float(rng.uniform(*config.desk_depth))
    width = float(rng.uniform(*config.desk_width))
    thickness = float(rng.uniform(*config.desk_top_thickness))
    hx, hy, leg = depth / 2.0, width / 2.0, config.leg_size
    boxes = [_box((-hx, -hy, height - thickness), (hx, hy, height))]
    for x in (-hx, hx - leg):
        for y in (-hy, hy - leg):
            boxes.append(_box((x, y, 0.0), (x + leg, y + leg, height - thickness)))
    params = {"height": height, "depth": depth, "width": width, "top_thickness": thickness}
    params["leg_size"] = leg
    return np.stack(boxes), height, (depth, width), params


def _sideboard(config: FurnitureConfig, rng: np.random.Generator):
    """A closed cabinet: top, bottom, two sides, back and front panels."""
    height = float(rng.uniform(*config.sideboard_height))
    depth = float(rng.uniform(*config.sideboard_depth))
    width = float(rng.uniform(*config.sideboard_width))
    hx, hy, p = depth / 2.0, width / 2.0, config.panel_thickness
    boxes = np.stack(
        [
            _box((-hx, -hy, height - p), (hx, hy, height)),
            _box((-hx, -hy, 0.0), (hx, hy, p)),
            _box((-hx, -hy, p), (hx, -hy + p, height - p)),
            _box((-hx, hy - p, p), (hx, hy, height - p)),
            _box((-hx, -hy + p, p), (-hx + p, hy - p, height - p)),
            _box((hx - p, -hy + p, p), (hx, hy - p, height - p)),
        ]
    )
    params = {"height": height, "depth": depth, "width": width, "panel_thickness": p}
    return boxes, height, (depth, width), params


def _shelf(config: FurnitureConfig, rng: np.random.Generator, cabinet: bool):
    """Boards between two side panels in front of a back panel, open at the front; a cabinet
    adds a top panel one pitch above its highest board. Shifted so that the boards' centre is
    at x = y = 0 (every board has the same footprint).

    Returns boxes, the boards' tops (k,), the undersides above them (k,), the boards'
    footprint (x, y) and the drawn numbers."""
    depth = float(rng.uniform(*(config.cabinet_depth if cabinet else config.shelf_depth)))
    width = float(rng.uniform(*config.shelf_width))
    thickness = float(rng.uniform(*config.board_thickness))
    pitch = float(rng.uniform(*config.board_pitch))
    count = int(rng.integers(config.boards[0], config.boards[1] + 1))
    lowest = float(rng.uniform(*config.lowest_board))
    p = config.panel_thickness
    tops = lowest + pitch * np.arange(count)
    undersides = np.append(tops[1:] - thickness, math.inf)
    height = float(tops[-1])
    if cabinet:
        height = float(tops[-1] + pitch)
        undersides[-1] = height - p
    # The boards span from the back panel's front face to the front, between the side panels.
    back, front, hy = -depth / 2.0 + p / 2.0, depth / 2.0 - p / 2.0, width / 2.0
    boxes = [
        _box((back - p, -hy, 0.0), (back, hy, height)),
        _box((back - p, -hy, 0.0), (front, -hy + p, height)),
        _box((back - p, hy - p, 0.0), (front, hy, height)),
    ]
    boxes += [_box((back, -hy + p, max(t - thickness, 0.0)), (front, hy - p, t)) for t in tops]
    if cabinet:
        boxes.append(_box((back, -hy + p, height - p), (front, hy - p, height)))
    params = {"height": height, "depth": depth, "width": width, "panel_thickness": p}
    params |= {"board_thickness": thickness, "pitch": pitch, "boards": float(count)}
    params["lowest_board"] = lowest
    return np.stack(boxes), tops, undersides, (depth - p, width - 2.0 * p), params
