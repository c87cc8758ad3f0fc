"""Scenes on furniture units in closed form (SPEC §10): boards above and back panels block
grasps, objects fit under the board above, the audit lifts out from under a board."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from gpnet_datagen.schemas.audit import AuditConfig
from gpnet_datagen.schemas.config import (
    AnnotationConfig,
    FurnitureConfig,
    GripperConfig,
    SceneConfig,
    TableConfig,
)
from gpnet_datagen.workers import annotate_object
from gpnet_datagen.workers.grasps.hinge import hinge_frames
from gpnet_datagen.workers.physics.lift import LiftSimulator
from gpnet_datagen.workers.scenes.clutter_scene import scene_object
from gpnet_datagen.workers.scenes.compose import compose_scene
from gpnet_datagen.workers.scenes.furniture import Unit
from gpnet_datagen.workers.scenes.scene_grasps import scene_free

GRIPPER = GripperConfig()
FURNITURE = FurnitureConfig()
CONFIG = AnnotationConfig.model_validate(
    {"stable_poses": {"max_poses": 1}, "mesh": {"width_min": 0.05, "width_max": 0.055}}
)
BOARD = 0.5  # m: the top of the board objects stand on


@pytest.fixture(scope="module")
def cube():
    return annotate_object(trimesh.creation.box((0.06, 0.06, 0.06)), CONFIG, seed=0)


def side(record) -> float:
    return float(np.ptp(record.vertices, axis=0).max())


def shelf(above: float | None, back: bool = True) -> Unit:
    """A hand-built shelf bay: a board topped at BOARD, a board whose underside is ``above``
    over it (none: a desk-like open top), a back panel at x = -0.15 if ``back``."""
    boxes = [[[-0.15, -0.4, BOARD - 0.02], [0.15, 0.4, BOARD]]]
    if above is not None:
        boxes.append([[-0.15, -0.4, BOARD + above], [0.15, 0.4, BOARD + above + 0.02]])
    if back:
        boxes.append([[-0.17, -0.4, 0.0], [-0.15, 0.4, BOARD + 0.5]])
    return Unit(
        kind="shelf" if above is not None else "desk",
        boxes=np.array(boxes, dtype=np.float64),
        surface_z=BOARD,
        region_size=(0.26, 0.3),
        headroom=math.inf if above is None else above,
        front_x=0.15,
        params={},
    )


def on_board(record, x: float = 0.0) -> np.ndarray:
    T = record.stable_poses.transforms[0].copy()  # resting on z = 0
    T[:2, 3] = (x, 0.0)
    T[2, 3] += BOARD
    return T


def on_unit(objects: dict, config: SceneConfig, unit: Unit, seed: int):
    """A scene of ``objects`` (id: SceneObject) composed on ``unit``, drawn from ``seed``."""
    return compose_scene(
        sorted(objects),
        objects.__getitem__,
        config,
        0.0,
        np.random.default_rng(seed),
        support=unit,
        headroom=FURNITURE.headroom,
    )


def approaches(record, T: np.ndarray) -> np.ndarray:
    """World approach direction (G, H, 3) of every hinge orientation."""
    frames = hinge_frames(record.grasps.centres, record.grasps.axes, GRIPPER.num_hinge_steps)
    return np.einsum("ij,ghj->ghi", T[:3, :3], frames[..., :3, 2])


def test_a_board_3_cm_above_blocks_every_top_down_grasp_a_desk_keeps(cube):
    T = on_board(cube)
    s = side(cube)
    down = approaches(cube, T)[..., 2] < -0.9
    assert down.any()
    low_shelf = shelf(above=s + 0.03)
    desk = shelf(above=None)
    on_shelf = scene_free([cube], T[None], GRIPPER, BOARD, low_shelf.boxes, FURNITURE.wrist_size)[0]
    on_desk = scene_free([cube], T[None], GRIPPER, BOARD, desk.boxes, FURNITURE.wrist_size)[0]
    assert not on_shelf[down].any()
    assert on_desk[down].any()
    assert not np.any(on_shelf & ~on_desk)  # a board above only ever takes orientations away


def test_a_grasp_from_behind_against_the_back_panel_is_not_free_one_from_the_front_is(cube):
    s = side(cube)
    T = on_board(cube, x=-0.15 + s / 2 + 0.002)  # 2 mm in front of the back panel
    towards = approaches(cube, T)
    desk = shelf(above=None)
    free = scene_free([cube], T[None], GRIPPER, BOARD, desk.boxes, FURNITURE.wrist_size)[0]
    from_behind = towards[..., 0] > 0.9  # moving towards +x: the gripper starts behind
    from_front = towards[..., 0] < -0.9
    assert from_behind.any() and from_front.any()
    assert not free[from_behind].any()
    assert free[from_front].any()


def test_objects_too_tall_for_the_board_above_are_never_placed_there(cube):
    tall = annotate_object(
        trimesh.creation.box((0.05, 0.05, 0.11)),
        CONFIG.model_copy(
            update={"stable_poses": CONFIG.stable_poses.model_copy(update={"max_poses": 6})}
        ),
        seed=0,
    )
    objects = {cube.object_id: scene_object(cube), tall.object_id: scene_object(tall)}
    heights = [
        float(np.ptp(tall.vertices @ T[:3, :3].T, axis=0)[2]) for T in tall.stable_poses.transforms
    ]
    headroom = (min(heights) + max(heights)) / 2 + FURNITURE.headroom  # lying fits, standing not
    unit = shelf(above=headroom)
    config = SceneConfig(arranged_objects=(3, 5), max_redraws=5)
    seen = 0
    for seed in range(8):
        composition = on_unit(objects, config, unit, seed)
        for oid, T in zip(composition.object_ids, composition.T_world_object, strict=True):
            pieces = objects[oid].pieces
            top = max(float((p @ T[2, :3]).max()) for p in pieces) + T[2, 3]
            assert top <= BOARD + headroom - FURNITURE.headroom + 1e-9
            assert T[2, 3] > BOARD  # on the board, not below it
            seen += oid == tall.object_id
    assert seen  # the tall box does stand there when it lies down


def test_the_audit_lifts_out_from_under_a_board_and_a_blocked_grasp_fails_at_pregrasp(cube):
    from gpnet_datagen.datagen.inspection.audit import retreat_distance

    s = side(cube)
    T = on_board(cube)
    unit = shelf(above=s + 0.03)
    audit = AuditConfig(friction=0.8)
    front = np.eye(4)  # closing along world y, approaching horizontally from the front (-x)
    front[:3, :3] = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    front[:3, 3] = T[:3, 3]
    top_down = np.eye(4)
    top_down[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    top_down[:3, 3] = T[:3, 3]
    back = retreat_distance(front, T, cube.vertices, unit.boxes, audit)
    assert back >= 0.15 - T[0, 3]  # far enough to clear the unit's front
    with LiftSimulator(cube.collision.pieces(), GRIPPER, TableConfig(), audit) as simulator:
        lifted = simulator.run(T, front, support_boxes=unit.boxes, retreat=back)
        blocked = simulator.run(T, top_down, support_boxes=unit.boxes, retreat=back)
    assert lifted.outcome == "lifted" and not lifted.approach_contact
    assert blocked.outcome == "pregrasp_contact"


def test_a_scene_that_cannot_stand_on_its_unit_is_committed_failed_naming_it(cube, tmp_path):
    from gpnet_datagen.datagen.task import process_scene
    from gpnet_datagen.schemas.config import RunConfig
    from gpnet_datagen.storage.info import store_info
    from gpnet_datagen.storage.writer import create_store, write_object

    config = RunConfig.model_validate(
        {
            "scenes": {"count": 1, "max_redraws": 1},
            "furniture": {"support": "shelf", "shelf_width": [0.6, 0.6]},
            "annotation": {"mesh": {"width_min": 0.2, "width_max": 0.2}},
        }
    )  # objects wider than any shelf's region: none can be placed
    big = annotate_object(trimesh.creation.box((0.06, 0.06, 0.06)), config.annotation, seed=0)
    url = str(tmp_path / "failed.zarr")
    store = create_store(url, config, 0)
    write_object(store, big, [])
    commit = process_scene("scene-000000", [big.object_id], config, 0, url)
    assert commit.status == "failed" and commit.support == "shelf"
    assert commit.reason in {"too_few_objects", "no_visible_board", "no_region"}
    assert store_info(url)["scene_failures"] == [{"scene": "scene-000000", "reason": commit.reason}]


def test_no_object_is_left_inside_the_units_boxes(cube):
    """SPEC §9: after settling no two bodies interpenetrate by more than 1 mm, the support's
    boxes included. A block standing on half the board takes placements the arranged draw
    does not test against the unit; physics cannot push a cube out of it, and such draws
    (seeds 3 and 4 left a cube 114 and 92 mm deep) are redrawn."""
    from gpnet_datagen.workers.scenes.contacts import support_penetration

    objects = {cube.object_id: scene_object(cube)}
    block = [[-0.15, -0.15, BOARD], [0.0, 0.15, BOARD + 0.3]]
    unit = shelf(above=None, back=False)
    unit = Unit(**{**unit.__dict__, "boxes": np.vstack([unit.boxes, [block]])})
    config = SceneConfig(arranged_objects=(2, 3), max_redraws=3)
    for seed in range(10):
        composition = on_unit(objects, config, unit, seed)
        placed = [objects[i] for i in composition.object_ids]
        depth = support_penetration(placed, composition.T_world_object, unit.boxes)
        assert depth.max() <= config.max_penetration, seed


def test_support_penetration_is_the_depth_inside_a_box(cube):
    from gpnet_datagen.workers.scenes.contacts import support_penetration

    obj = scene_object(cube)
    unit = shelf(above=None, back=False)
    for sunk in (0.0, 0.005):
        T = on_board(cube)
        T[2, 3] -= sunk
        depth = support_penetration([obj], T[None], unit.boxes)
        assert depth[0] == pytest.approx(sunk, abs=2e-4)
