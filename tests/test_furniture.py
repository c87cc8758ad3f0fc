"""Furniture units and the robot-head cameras in front of them (SPEC §10)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import trimesh
from trimesh.ray.ray_triangle import RayMeshIntersector

from gpnet_datagen.render.cameras import project
from gpnet_datagen.render.head_cameras import head_camera
from gpnet_datagen.schemas.config import CameraConfig, FurnitureConfig, SceneConfig
from gpnet_datagen.workers.scenes.furniture import (
    UNIT_KINDS,
    Unit,
    draw_kind,
    draw_unit,
    inside_boxes,
    open_table,
    segment_hits_boxes,
    visible_boards,
)

FURNITURE, CAMERAS, SCENES = FurnitureConfig(), CameraConfig(), SceneConfig()
REGION, EROSION = SCENES.region_size, SCENES.erosion


def _draw(kind: str, seed: int, config: FurnitureConfig = FURNITURE) -> Unit:
    rng = np.random.default_rng(seed)
    return draw_unit(kind, config, REGION, EROSION, rng, cameras=CAMERAS)


def _units(kind: str, count: int) -> list[Unit]:
    """``count`` units of ``kind``; seeds whose cabinet shows no board (rare) are skipped."""
    units, seed = [], 0
    while len(units) < count:
        try:
            units.append(_draw(kind, seed))
        except ValueError as error:
            assert "no board" in str(error)
        seed += 1
    assert seed < 1.05 * count, "too many units without a visible board"
    return units


def _within(value: float, bounds: tuple[float, float]) -> bool:
    return bounds[0] - 1e-12 <= value <= bounds[1] + 1e-12


def _surface_box(unit: Unit) -> np.ndarray:
    """The box whose top face holds the region centre."""
    boxes = unit.boxes
    under = (boxes[:, 0, :2] <= 0.0).all(1) & (boxes[:, 1, :2] >= 0.0).all(1)
    top = np.isclose(boxes[:, 1, 2], unit.surface_z)
    (index,) = np.flatnonzero(under & top)
    return boxes[index]


# --- closed-form helpers -------------------------------------------------------------------


def test_inside_boxes_counts_faces_and_nothing_outside():
    boxes = np.array([[[0, 0, 0], [1, 1, 1]], [[2, 0, 0], [3, 1, 1]]], dtype=float)
    points = np.array([[0.5, 0.5, 0.5], [1, 1, 1], [1.5, 0.5, 0.5], [2.5, 0.5, 1.01]])
    np.testing.assert_array_equal(inside_boxes(points, boxes), [True, True, False, False])
    assert not inside_boxes(points, np.zeros((0, 2, 3))).any()


def test_segment_hits_boxes_by_hand():
    box = np.array([[[0, 0, 0], [1, 1, 1]]], dtype=float)
    start = np.array([-1.0, 0.5, 0.5])
    ends = np.array(
        [
            [2.0, 0.5, 0.5],  # straight through
            [-0.5, 0.5, 0.5],  # stops short
            [2.0, 1.5, 0.5],  # diagonally through: y = 5/6 at x = 0
            [2.0, 2.0, 0.5],  # touches the edge x = 0, y = 1
            [2.0, 3.5, 0.5],  # misses diagonally: y = 1.5 at x = 0
            [-1.0, 0.5, 3.0],  # parallel to the x slab, outside it
            [0.0, 0.5, 0.5],  # ends on the face
        ]
    )
    np.testing.assert_array_equal(
        segment_hits_boxes(start, ends, box), [True, False, True, True, False, False, True]
    )
    inside = segment_hits_boxes(np.array([0.5, 0.5, 0.5]), np.array([[0.6, 0.5, 0.5]]), box)
    assert inside.all()
    assert not segment_hits_boxes(start, ends, np.zeros((0, 2, 3))).any()


# --- units -----------------------------------------------------------------------------------


def test_draw_kind_passes_support_through_and_mixes_the_four_units():
    rng = np.random.default_rng(0)
    for support in ("table", "desk", "shelf"):
        assert draw_kind(FurnitureConfig(support=support), rng) == support
    kinds = [draw_kind(FurnitureConfig(support="mixed"), rng) for _ in range(2000)]
    counts = np.array([kinds.count(kind) for kind in UNIT_KINDS])
    assert counts.sum() == 2000 and (np.abs(counts - 500) < 90).all()


def test_the_open_table_is_a_support_without_boxes_and_physics_gives_it_its_slab():
    """The open table is a support like the units: no boxes (a plane in closed form), open
    above, its region where the scenes put it; composing on it is composing on the table."""
    from gpnet_datagen.schemas.config import SceneConfig
    from gpnet_datagen.workers.scenes.site import site_of

    unit = open_table(0.25, (0.1, -0.05), (0.3, 0.3))
    assert unit.kind == "table" and unit.boxes.shape == (0, 2, 3) and unit.params == {}
    assert unit.surface_z == 0.25 and unit.headroom == math.inf
    assert unit.region_center == (0.1, -0.05) and unit.region_size == (0.3, 0.3)
    config = SceneConfig(region_center=(0.1, -0.05), region_size=(0.3, 0.3))
    on_unit, on_table = (site_of(config, 0.25, s, table_size=(2.0, 1.0)) for s in (unit, None))
    np.testing.assert_array_equal(on_unit.boxes, [[[-1.0, -0.5, 0.15], [1.0, 0.5, 0.25]]])
    for a, b in zip(dataclasses.astuple(on_unit), dataclasses.astuple(on_table), strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("kind", UNIT_KINDS)
def test_units_stay_in_spec_ranges_and_region_lies_on_the_surface(kind):
    f = FURNITURE
    for unit in _units(kind, 300):
        p, boxes = unit.params, unit.boxes
        assert unit.kind == kind and boxes.shape[1:] == (2, 3)
        assert (boxes[:, 1] > boxes[:, 0]).all() and boxes[:, 0, 2].min() == 0.0
        if kind == "desk":
            assert _within(p["height"], f.desk_height_range)
            assert _within(p["depth"], f.desk_depth) and _within(p["width"], f.desk_width)
            assert _within(p["top_thickness"], f.desk_top_thickness)
            top, legs = boxes[0], boxes[1:]
            assert len(legs) == 4 and top[1, 2] == p["height"] == unit.surface_z
            np.testing.assert_allclose(top[1, :2] - top[0, :2], [p["depth"], p["width"]])
            np.testing.assert_allclose(top[1, 2] - top[0, 2], p["top_thickness"])
            np.testing.assert_allclose(legs[:, 1, :2] - legs[:, 0, :2], f.leg_size)
            np.testing.assert_allclose(legs[:, 1, 2], top[0, 2])
            assert (legs[:, 0, :2] >= top[0, :2]).all() and (legs[:, 1, :2] <= top[1, :2]).all()
        elif kind == "sideboard":
            assert _within(p["height"], f.sideboard_height)
            assert _within(p["depth"], f.sideboard_depth)
            assert _within(p["width"], f.sideboard_width)
            extent = boxes[:, 1].max(0) - boxes[:, 0].min(0)
            np.testing.assert_allclose(extent, [p["depth"], p["width"], p["height"]])
            # Closed: from inside, every way out meets a panel.
            centre = np.array([0.0, 0.0, p["height"] / 2.0])
            outward = centre + 5.0 * np.vstack([np.eye(3), -np.eye(3)])
            assert segment_hits_boxes(centre, outward, boxes).all()
            assert not inside_boxes(centre[None], boxes).any()
        else:
            depth = f.cabinet_depth if kind == "cabinet" else f.shelf_depth
            assert _within(p["depth"], depth) and _within(p["width"], f.shelf_width)
            assert _within(p["board_thickness"], f.board_thickness)
            assert _within(p["pitch"], f.board_pitch)
            assert _within(p["lowest_board"], f.lowest_board)
            count = int(p["boards"])
            assert f.boards[0] <= count <= f.boards[1] and count == p["boards"]
            board = int(p["board"])
            assert 0 <= board < count
            np.testing.assert_allclose(unit.surface_z, p["lowest_board"] + board * p["pitch"])
            highest = p["lowest_board"] + (count - 1) * p["pitch"]
            assert len(boxes) == 3 + count + (kind == "cabinet")
            expected = highest + (p["pitch"] if kind == "cabinet" else 0.0)
            np.testing.assert_allclose(boxes[:, 1, 2].max(), expected)
            if board < count - 1:
                np.testing.assert_allclose(unit.headroom, p["pitch"] - p["board_thickness"])
            elif kind == "cabinet":
                np.testing.assert_allclose(unit.headroom, p["pitch"] - f.panel_thickness)
            else:
                assert unit.headroom == math.inf
            # Open front: nothing between the board and the front plane, below the headroom.
            mouth = min(unit.headroom, 0.1) / 2.0
            ahead = np.array([[unit.front_x + 1.0, 0.0, unit.surface_z + mouth]])
            start = np.array([0.0, 0.0, unit.surface_z + mouth])
            assert not segment_hits_boxes(start, ahead, boxes).any()
        surface = _surface_box(unit)
        half = np.asarray(unit.region_size) / 2.0
        assert (np.asarray(unit.region_size) <= np.asarray(REGION) + 1e-12).all()
        assert (surface[0, :2] + EROSION <= -half + 1e-12).all()
        assert (half <= surface[1, :2] - EROSION + 1e-12).all()
        np.testing.assert_allclose(unit.front_x, boxes[:, 1, 0].max())
        np.testing.assert_allclose(surface[1, 0], unit.front_x)


def test_boards_are_drawn_among_the_visible_not_the_largest_only():
    for kind in ("shelf", "cabinet"):
        chosen = {int(unit.params["board"]) for unit in _units(kind, 200)}
        assert len(chosen) >= 3, chosen


# --- cameras ---------------------------------------------------------------------------------


def _mesh(boxes: np.ndarray) -> trimesh.Trimesh:
    parts = [
        trimesh.creation.box(
            extents=high - low,
            transform=trimesh.transformations.translation_matrix((low + high) / 2),
        )
        for low, high in boxes
    ]
    return trimesh.util.concatenate(parts)


@pytest.mark.parametrize("kind", UNIT_KINDS)
def test_head_cameras_stand_in_front_and_see_the_region_centre(kind):
    f, c = FURNITURE, CAMERAS
    rng = np.random.default_rng(7)
    for unit in _units(kind, 40):
        caster = RayMeshIntersector(_mesh(unit.boxes))
        centre = np.array([0.0, 0.0, unit.surface_z])
        for _ in range(3):
            camera = head_camera(unit, f, c, SCENES.lookat_offset, rng)
            position = camera.T_world_camera[:3, 3]
            low, high = unit.boxes[:, 0], unit.boxes[:, 1]
            assert not ((position >= low) & (position <= high)).all(1).any()
            assert _within(position[2], f.camera_height)
            distance = float(np.linalg.norm(position - centre))
            assert _within(distance, (c.distance_min, c.distance_max))
            azimuth = math.degrees(math.atan2(position[1], position[0]))
            assert abs(azimuth) <= f.camera_azimuth_deg + 1e-9
            assert abs(camera.T_world_camera[2, 0]) < 1e-12  # no roll: image x horizontal
            if kind == "desk":
                polar = math.degrees(math.acos((position[2] - centre[2]) / distance))
                assert _within(polar, (c.polar_min_deg, c.polar_max_deg))
            # An independent line of sight: the first hit of a ray from the camera.
            direction = (centre - position) / distance
            hits, _, _ = caster.intersects_location(position[None], direction[None])
            first = np.linalg.norm(hits - position, axis=1).min()
            assert first == pytest.approx(distance, abs=1e-6)
            in_camera = camera.T_camera_world[:3, :3] @ centre + camera.T_camera_world[:3, 3]
            assert in_camera[2] > 0
            u, v = project(in_camera[None], camera.intrinsics)[0]
            assert 0 <= u < camera.width and 0 <= v < camera.height


def test_desk_cameras_keep_the_polar_bounds():
    cameras = CameraConfig(polar_min_deg=30.0, polar_max_deg=45.0)
    rng = np.random.default_rng(3)
    unit = _draw("desk", 3)
    for _ in range(50):
        camera = head_camera(unit, FURNITURE, cameras, 0.1, rng)
        offset = camera.T_world_camera[:3, 3] - [0.0, 0.0, unit.surface_z]
        polar = math.degrees(math.acos(offset[2] / np.linalg.norm(offset)))
        assert 30.0 - 1e-9 <= polar <= 45.0 + 1e-9


def _bare(surface_z: float, boxes: np.ndarray | None = None) -> Unit:
    boxes = np.zeros((0, 2, 3)) if boxes is None else boxes
    return Unit("shelf", boxes, surface_z, (0.2, 0.2), math.inf, 0.2, {})


def test_high_surface_looks_up_low_surface_looks_down():
    rng = np.random.default_rng(11)
    assert FURNITURE.camera_height[1] < 1.7 and FURNITURE.camera_height[0] > 0.4
    for surface_z, sign in ((1.7, 1.0), (0.4, -1.0)):
        for _ in range(50):
            camera = head_camera(_bare(surface_z), FURNITURE, CAMERAS, 0.1, rng)
            axis = camera.T_world_camera[:3, 2]
            assert sign * axis[2] > 0
            # The optical axis passes through a target on the surface plane near the centre.
            position = camera.T_world_camera[:3, 3]
            t = (surface_z - position[2]) / axis[2]
            target = position + t * axis
            assert t > 0 and (np.abs(target[:2]) <= 0.1 + 1e-9).all()


def test_top_of_a_board_above_every_head_is_never_seen():
    board = np.array([[[-0.2, -0.3, 1.68], [0.2, 0.3, 1.7]]])
    with pytest.raises(ValueError, match="no head camera"):
        head_camera(_bare(1.7, board), FURNITURE, CAMERAS, 0.1, np.random.default_rng(0))


def test_board_hidden_by_the_board_above_is_never_chosen():
    """Lowest board at 0.05 m, the next one's underside at 0.31 m, 0.2 m deep to the front.
    The line of sight from any head (at least 0.95 m above the board, at most 1.1 m from its
    centre) climbs to the underside above within 0.152 m of the centre, inside that board:
    no head sees it. The two boards above are seen."""
    config = FurnitureConfig(
        shelf_depth=(0.4, 0.4),
        shelf_width=(0.8, 0.8),
        board_thickness=(0.04, 0.04),
        board_pitch=(0.3, 0.3),
        boards=(3, 3),
        lowest_board=(0.05, 0.05),
    )
    s0, underside = 0.05, 0.05 + 0.3 - 0.04
    rise = config.camera_height[0] - s0
    ratio = math.sqrt(CAMERAS.distance_max**2 - rise**2) / rise
    crossing = (underside - s0) * ratio
    unit = _draw("shelf", 0, config)
    footprint = _surface_box(unit)
    assert crossing < min(-footprint[0, 0], footprint[1, 0], -footprint[0, 1], footprint[1, 1])

    tops = np.array([0.05, 0.35, 0.65])
    seen = visible_boards(unit.boxes, tops, config, CAMERAS, np.random.default_rng(1))
    np.testing.assert_array_equal(seen, [False, True, True])
    chosen = [int(_draw("shelf", seed, config).params["board"]) for seed in range(60)]
    assert 0 not in chosen and {1, 2} <= set(chosen)


# --- determinism -----------------------------------------------------------------------------


@pytest.mark.parametrize("kind", UNIT_KINDS)
def test_same_seed_same_unit_and_cameras(kind):
    def draw(seed: int):
        rng = np.random.default_rng(seed)
        unit = draw_unit(kind, FURNITURE, REGION, EROSION, rng, cameras=CAMERAS)
        return unit, [head_camera(unit, FURNITURE, CAMERAS, 0.1, rng) for _ in range(3)]

    (a, views_a), (b, views_b), (other, _) = draw(5), draw(5), draw(6)
    assert np.array_equal(a.boxes, b.boxes) and a.params == b.params
    assert (a.surface_z, a.region_size, a.headroom, a.front_x) == (
        b.surface_z,
        b.region_size,
        b.headroom,
        b.front_x,
    )
    for one, two in zip(views_a, views_b, strict=True):
        assert np.array_equal(one.T_world_camera, two.T_world_camera)
        assert np.array_equal(one.intrinsics, two.intrinsics)
    assert not np.array_equal(a.boxes, other.boxes)
