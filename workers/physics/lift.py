"""Lift tests in pybullet: does a grasp pick the object up off the table?

World frame as SPEC §0: the table top at ``z = table.top_z``, gravity along -z. Grasp frame as
SPEC §5: origin at the grasp centre, +x the closing axis, +z the approach direction. The gripper
is the box model of :func:`workers.grasps.gripper.gripper_boxes`: the palm is the base of a
multibody held by a fixed constraint (the arm, with a bounded force), the fingers ride on prismatic
joints along x and close under a bounded force. With a robot description's hand (SPEC §12)
the gripper is that hand's URDF (:mod:`workers.hands.hand_pybullet`): its palm the base, held by the
same constraint at the tool frame, every finger joint driven by its own motor under the same
force bound.
"""

from __future__ import annotations

import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gpnet_datagen.schemas.audit import AuditConfig, Outcome
from gpnet_datagen.schemas.config import GripperConfig, TableConfig
from gpnet_datagen.schemas.scenes import OPEN_TABLE_THICKNESS
from gpnet_datagen.workers.frames import xyzw_from_matrix
from gpnet_datagen.workers.grasps.gripper import gripper_boxes
from gpnet_datagen.workers.hands.hand import HandModel
from gpnet_datagen.workers.hands.hand_pybullet import (
    HandBody,
    drive_fingers,
    load_hand,
    set_opening,
    write_hand_urdf,
)
from gpnet_datagen.workers.hands.hand_source import HandFiles
from gpnet_datagen.workers.physics.physics import (
    StaticBox,
    World,
    WorldSettings,
    piece_hulls,
    write_pieces_obj,
)


@dataclass(frozen=True)
class LiftResult:
    """Outcome of one lift test.

    rise : metres the object's centre of mass rose, end of hold minus start
    approach_contact : whether the gripper touched the object between pre-grasp and grasp
    turn_deg : how far the object turned in the gripper from the end of closing to the end
        of the hold (pivoting about the closing axis), degrees
    """

    outcome: Outcome
    rise: float
    approach_contact: bool
    turn_deg: float

    @property
    def success(self) -> bool:
        return self.outcome == "lifted"


@dataclass(frozen=True)
class LiftRules:
    """How a lift test opens, retreats and judges (defaults: SPEC §13's strict protocol).

    widest : a hand opens to its widest before the approach (else to the grasp's width plus
        its clearances); the box model always opens to ``gripper.opening``
    side_grasp_deg : None: the hand lifts along world +z; a number: only a grasp whose
        approach is more than this from straight down lifts along +z, any other backs along
        its approach
    success : ``held_rise``: both fingers hold it and it rose ``success_rise`` of the lift;
        ``touch_open``: the hand touches it and is open more than ``open_fraction`` of its
        widest
    """

    widest: bool = False
    side_grasp_deg: float | None = None
    success: str = "held_rise"
    open_fraction: float = 0.1


_TOUCH = 1e-3  # m: a finger within this of the object (Bullet's contact margin) touches it
# The table and a unit's boxes: friction 1, so the object's own is the contact's (see _object).
_SUPPORT_FRICTION = 1.0
_TABLE_THICKNESS = OPEN_TABLE_THICKNESS  # m, below table.top_z


class LiftSimulator:
    """A world (:class:`workers.physics.physics.World`) that runs lift tests of one gripper on one
    object.

    Each test resets the whole world, so tests do not depend on one another. With ``hand``
    (the model of ``gripper.hand``) and its ``hand_files``, the gripper is that hand, loaded
    from a URDF written once into this simulator's folder; without, the box model.
    """

    def __init__(
        self,
        pieces: list[np.ndarray],
        gripper: GripperConfig,
        table: TableConfig,
        config: AuditConfig,
        table_size: tuple[float, float] = (2.0, 2.0),
        hand: HandModel | None = None,
        hand_files: HandFiles | None = None,
    ) -> None:
        if hand is not None and (hand_files is None or gripper.hand is None):
            raise ValueError("a hand's lift tests need its files and gripper.hand")
        self.pieces = pieces
        self.hand = hand
        self.gripper = gripper
        self.table = table
        self.table_size = table_size
        self.config = config
        self._folder = tempfile.TemporaryDirectory(prefix="datagen-lift-")
        self._pieces_file = Path(self._folder.name, "object.obj")
        if len(pieces) > 1:
            write_pieces_obj(piece_hulls(pieces), self._pieces_file)
        self._hand_urdf = None
        if hand is not None and hand_files is not None:
            folder = Path(self._folder.name, "hand")
            self._hand_urdf = write_hand_urdf(hand, hand_files, folder, config)
        self.world = World(WorldSettings(config.time_step, config.solver_iterations))
        self._p, self.client = self.world.p, self.world.client

    def close(self) -> None:
        self.world.close()
        self.client = -1
        self._folder.cleanup()

    def __enter__(self) -> LiftSimulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def run(
        self,
        T_world_object: np.ndarray,
        T_world_grasp: np.ndarray,
        friction: float | None = None,
        neighbours: Sequence[tuple[list[np.ndarray], np.ndarray]] = (),
        support_boxes: np.ndarray | None = None,
        retreat: float = 0.0,
        width: float | None = None,
        rules: LiftRules | None = None,
    ) -> LiftResult:
        """Settle, pre-grasp, approach, close, lift and hold.

        ``friction`` is the object's friction for this test (default: the config's, which must
        then be a number). ``neighbours`` are the other objects of a scene, each its convex
        pieces (object frame) and ``T_world_object`` (4, 4): free bodies of the same mass and
        friction, in place, that the gripper must not touch before it grasps (SPEC §9).
        ``support_boxes`` (U, 2, 3) world min/max corners are a furniture unit's static boxes
        (SPEC §10), which the gripper must not touch before it grasps either; under a board
        the held object first retreats ``retreat`` metres along the approach's reverse, then
        lifts. ``width`` is the grasp's width (m, the distance between its contacts): a hand
        approaches opened to it plus twice ``gripper.clearance`` plus its ``pregrasp_gap`` (at
        most its widest), as its collisions were checked; the box model ignores it.
        ``rules`` (default: :class:`LiftRules`' defaults, the strict protocol's) say how the
        hand opens, retreats and what counts as success.

        T_world_object, T_world_grasp : (4, 4) float64. The object first settles alone on the
        table; the grasp then moves with it, so a pose that sinks or shifts a little (contact
        margins, a table below z = 0) is grasped where the label meant.
        """
        p, c, cfg = self._p, self.client, self.config
        rules = rules if rules is not None else LiftRules()
        if self.hand is not None and width is None:
            raise ValueError("a hand's lift test needs the grasp's width")
        self.world.reset(self._settings(support_boxes))
        table, *unit = self.world.supports
        if friction is None:
            if not isinstance(cfg.friction, float | int):
                raise ValueError("friction 'sampled' needs each trial's friction drawn first")
            friction = float(cfg.friction)
        body = self._object(T_world_object, friction)
        others = [self._neighbour(pieces, T, friction) for pieces, T in neighbours]
        self._settle(cfg.settle_time)
        T_settled = self._pose(body)
        shift = T_settled @ np.linalg.inv(T_world_object)
        if (
            np.linalg.norm(T_settled[:3, 3] - T_world_object[:3, 3]) > cfg.settle_tolerance
            or _angle_deg(shift[:3, :3]) > cfg.settle_turn_deg
        ):
            return LiftResult("unstable_pose", 0.0, False, 0.0)
        T_world_grasp = shift @ T_world_grasp
        start = T_settled[:3, 3]

        T_pre = T_world_grasp @ _translation(0.0, 0.0, -cfg.pregrasp_distance)
        if self.hand is None:
            gripper, arm = self._gripper(T_pre)
            fingers: tuple[tuple[int, ...], ...] = ((0,), (1,))
        else:
            assert width is not None
            s_open = self._pregrasp_state(width, rules.widest)
            hand, arm = self._hand_gripper(T_pre, s_open)
            gripper, fingers = hand.body, hand.fingers
        p.performCollisionDetection(physicsClientId=c)
        if any(self._touching(gripper, b) for b in (body, table, *others, *unit)):
            return LiftResult("pregrasp_contact", 0.0, False, 0.0)

        approach_contact = False
        for pose in _path(T_pre, T_world_grasp, cfg.pregrasp_distance, cfg):
            self._move(arm, pose)
            p.stepSimulation(physicsClientId=c)
            approach_contact = approach_contact or any(
                self._touching(gripper, b) for b in (body, *others)
            )
        if approach_contact and cfg.fail_on_approach_contact:
            return LiftResult("approach_contact", 0.0, True, 0.0)

        if self.hand is None:
            closed = 0.5 * self.gripper.opening
            for joint in (0, 1):
                p.setJointMotorControl2(
                    gripper,
                    joint,
                    p.POSITION_CONTROL,
                    targetPosition=closed,
                    force=cfg.grip_force,
                    maxVelocity=cfg.speed,
                    physicsClientId=c,
                )
            closing = closed / cfg.speed
        else:
            closing = drive_fingers(p, c, self.hand, hand, 0.0, cfg.grip_force, s_open, cfg.speed)
        self._settle(closing + cfg.squeeze_time)
        T_held = np.linalg.inv(self._pose(gripper)) @ self._pose(body)

        T_from = T_world_grasp
        if retreat > 0:  # out from under the board above, along the way the gripper came in
            T_from = T_world_grasp @ _translation(0.0, 0.0, -retreat)
            for pose in _path(T_world_grasp, T_from, retreat, cfg):
                self._move(arm, pose)
                p.stepSimulation(physicsClientId=c)
        T_lift = retreat_pose(T_from, cfg.lift_height, rules.side_grasp_deg)
        for pose in _path(T_from, T_lift, cfg.lift_height, cfg):
            self._move(arm, pose)
            p.stepSimulation(physicsClientId=c)
        self._settle(cfg.hold_time)

        T_end = np.linalg.inv(self._pose(gripper)) @ self._pose(body)
        turn = _angle_deg(T_end[:3, :3] @ T_held[:3, :3].T)
        rise = float(self._pose(body)[2, 3] - start[2])
        touched = {
            contact[3]  # link of the gripper: ``fingers`` holds each finger's links
            for contact in p.getContactPoints(gripper, body, physicsClientId=c)
            if contact[8] < _TOUCH
        }
        if rules.success == "touch_open":
            widest = self.gripper.opening if self.hand is None else self.hand.opening_range[1]
            if touched and self._opening(gripper) > rules.open_fraction * widest:
                return LiftResult("lifted", rise, approach_contact, turn)
        else:
            held = all(touched.intersection(finger) for finger in fingers)
            if rise >= cfg.success_rise * cfg.lift_height and held:
                return LiftResult("lifted", rise, approach_contact, turn)
        outcome: Outcome = "dropped" if touched else "not_lifted"
        return LiftResult(outcome, rise, approach_contact, turn)

    def _settings(self, support_boxes: np.ndarray | None) -> WorldSettings:
        """The audit's step and solver; the table first, then a unit's boxes (U, 2, 3)."""
        table = StaticBox.table(
            self.table.top_z, self.table_size, _TABLE_THICKNESS, _SUPPORT_FRICTION
        )
        boxes = support_boxes if support_boxes is not None else np.zeros((0, 2, 3))
        unit = [StaticBox.between(low, high, _SUPPORT_FRICTION) for low, high in boxes]
        return WorldSettings(
            self.config.time_step, self.config.solver_iterations, supports=(table, *unit)
        )

    def _object(self, T_world_object: np.ndarray, friction: float) -> int:
        # Bullet multiplies the lateral friction of two bodies and combines spinning friction as
        # spin_a * mu_b + spin_b * mu_a: with fingers and table at lateral 1 and spin 0, the
        # object's own values are the effective coefficients of every contact it makes.
        return self.world.add_convex(
            self.pieces,
            self.config.object_mass,
            friction,
            pieces_obj=self._pieces_file,
            T_world_object=T_world_object,
            spinningFriction=self.config.torsional_friction,
            collisionMargin=self.config.collision_margin,
        )

    def _neighbour(
        self, pieces: list[np.ndarray], T_world_object: np.ndarray, friction: float
    ) -> int:
        """Another object of the scene, free, in place."""
        body = self.world.add_convex(pieces, self.config.object_mass, friction)
        self.world.place(body, T_world_object)
        self.world.set_dynamics(
            body,
            spinningFriction=self.config.torsional_friction,
            collisionMargin=self.config.collision_margin,
        )
        return body

    def _gripper(self, T_world_grasp: np.ndarray) -> tuple[int, int]:
        """The open gripper at a grasp pose; returns (body, arm constraint)."""
        p, c, cfg = self._p, self.client, self.config
        boxes = gripper_boxes(self.gripper)
        centres, halves = boxes.mean(axis=1), 0.5 * (boxes[:, 1] - boxes[:, 0])
        palm = p.createCollisionShape(
            p.GEOM_BOX,
            halfExtents=halves[2].tolist(),
            collisionFramePosition=centres[2].tolist(),
            physicsClientId=c,
        )
        fingers = [
            p.createCollisionShape(p.GEOM_BOX, halfExtents=halves[k].tolist(), physicsClientId=c)
            for k in (0, 1)
        ]
        body = p.createMultiBody(
            cfg.gripper_mass,
            palm,
            basePosition=T_world_grasp[:3, 3].tolist(),
            baseOrientation=xyzw_from_matrix(T_world_grasp[:3, :3]),
            linkMasses=[cfg.finger_mass] * 2,
            linkCollisionShapeIndices=fingers,
            linkVisualShapeIndices=[-1, -1],
            linkPositions=[centres[0].tolist(), centres[1].tolist()],
            linkOrientations=[(0, 0, 0, 1)] * 2,
            linkInertialFramePositions=[(0, 0, 0)] * 2,
            linkInertialFrameOrientations=[(0, 0, 0, 1)] * 2,
            linkParentIndices=[0, 0],
            linkJointTypes=[p.JOINT_PRISMATIC] * 2,
            linkJointAxis=[(1, 0, 0), (-1, 0, 0)],
            physicsClientId=c,
        )
        for link in (-1, 0, 1):  # see _object for why 1 and 0
            p.changeDynamics(
                body, link, lateralFriction=1.0, spinningFriction=0.0, physicsClientId=c
            )
        for joint in (0, 1):
            p.setJointMotorControl2(
                body,
                joint,
                p.POSITION_CONTROL,
                targetPosition=0.0,
                force=cfg.grip_force,
                physicsClientId=c,
            )
        arm = p.createConstraint(
            body,
            -1,
            -1,
            -1,
            p.JOINT_FIXED,
            (0, 0, 0),
            (0, 0, 0),
            T_world_grasp[:3, 3].tolist(),
            childFrameOrientation=xyzw_from_matrix(T_world_grasp[:3, :3]),
            physicsClientId=c,
        )
        p.changeConstraint(arm, maxForce=cfg.arm_force, physicsClientId=c)
        return int(body), int(arm)

    def _pregrasp_state(self, width: float, widest_open: bool = False) -> float:
        """The hand's opening state at the pre-grasp: the grasp's ``width`` plus twice the
        clearance plus the hand's pregrasp_gap, at most its widest (as
        :func:`workers.hands.hand_collision.sweep_hand` checked it); with ``widest_open``, its
        widest."""
        assert self.hand is not None and self.gripper.hand is not None
        widest = self.hand.opening_range[1]
        if widest_open:
            return float(self.hand.state_for_width(np.array([widest]))[0])
        gap = 2.0 * self.gripper.clearance + self.gripper.hand.pregrasp_gap
        return float(self.hand.state_for_width(np.array([min(width + gap, widest)]))[0])

    def _hand_gripper(self, T_world_grasp: np.ndarray, s: float) -> tuple[HandBody, int]:
        """The hand opened to state ``s`` with its tool frame at T_world_grasp (4, 4); returns
        (the loaded hand, arm constraint). The constraint holds the tool frame, so the arm
        moves the hand exactly as the box gripper (whose base frame is the grasp frame)."""
        p, c, cfg = self._p, self.client, self.config
        assert self.hand is not None and self._hand_urdf is not None
        T_tool_palm = self.hand.T_tool_links(np.array([s]))[0, 0]
        T_palm_tool = np.linalg.inv(T_tool_palm)
        hand = load_hand(p, c, self._hand_urdf, T_world_grasp @ T_tool_palm)
        set_opening(p, c, self.hand, hand, s)
        drive_fingers(p, c, self.hand, hand, s, cfg.grip_force)  # held open
        for link in range(-1, p.getNumJoints(hand.body, physicsClientId=c)):  # see _object
            p.changeDynamics(
                hand.body, link, lateralFriction=1.0, spinningFriction=0.0, physicsClientId=c
            )
        # the base's inertial frame is the palm link's (workers.hands.hand_pybullet), so the
        # constraint's parent frame is the tool frame in the palm's
        arm = p.createConstraint(
            hand.body,
            -1,
            -1,
            -1,
            p.JOINT_FIXED,
            (0, 0, 0),
            T_palm_tool[:3, 3].tolist(),
            T_world_grasp[:3, 3].tolist(),
            parentFrameOrientation=xyzw_from_matrix(T_palm_tool[:3, :3]),
            childFrameOrientation=xyzw_from_matrix(T_world_grasp[:3, :3]),
            physicsClientId=c,
        )
        p.changeConstraint(arm, maxForce=cfg.arm_force, physicsClientId=c)
        return hand, int(arm)

    def _move(self, arm: int, pose: np.ndarray) -> None:
        self._p.changeConstraint(
            arm,
            jointChildPivot=pose[:3, 3].tolist(),
            jointChildFrameOrientation=xyzw_from_matrix(pose[:3, :3]),
            maxForce=self.config.arm_force,
            physicsClientId=self.client,
        )

    def _opening(self, gripper: int) -> float:
        """The distance between the fingers now, m: the box model's opening less both joints'
        travel; a hand's width at the opening state its first driven joint is at."""
        p, c = self._p, self.client
        if self.hand is None:
            travel = sum(p.getJointState(gripper, j, physicsClientId=c)[0] for j in (0, 1))
            return float(self.gripper.opening - travel)
        name, (low, high) = next(iter(self.hand.drive.items()))
        joints = {
            p.getJointInfo(gripper, j, physicsClientId=c)[1].decode(): j
            for j in range(p.getNumJoints(gripper, physicsClientId=c))
        }
        value = p.getJointState(gripper, joints[name], physicsClientId=c)[0]
        state = (value - low) / (high - low) if high != low else 1.0
        state = 1.0 - state if self.hand.flip else state
        return float(self.hand.width(np.array([np.clip(state, 0.0, 1.0)]))[0])

    def _settle(self, seconds: float) -> None:
        self.world.step(int(np.ceil(seconds / self.config.time_step)))

    def _touching(self, a: int, b: int) -> bool:
        points = self._p.getClosestPoints(a, b, 0.0, physicsClientId=self.client)
        return any(point[8] < 0.0 for point in points)

    def _pose(self, body: int) -> np.ndarray:
        """(4, 4) world pose of a body's base (for the object: its centre of mass)."""
        return self.world.pose(body)


def retreat_pose(
    T_world_grasp: np.ndarray, distance: float, side_grasp_deg: float | None
) -> np.ndarray:
    """Where the hand goes after it closed, (4, 4): ``distance`` up along world +z; with
    ``side_grasp_deg``, only a side grasp (its approach, +z of the grasp frame, more than that
    many degrees from straight down) goes up, any other backs ``distance`` along its approach
    (the authors' rule)."""
    up = _translation(0.0, 0.0, distance) @ T_world_grasp
    if side_grasp_deg is None:
        return up
    down = float(np.degrees(np.arccos(np.clip(-T_world_grasp[2, 2], -1.0, 1.0))))
    if down > side_grasp_deg:
        return up
    return T_world_grasp @ _translation(0.0, 0.0, -distance)


def _path(start: np.ndarray, end: np.ndarray, length: float, config: AuditConfig):
    """Poses from ``start`` to ``end`` (same rotation) at ``config.speed``, one per step."""
    steps = max(1, int(np.ceil(length / config.speed / config.time_step)))
    for t in np.linspace(0.0, 1.0, steps + 1)[1:]:
        pose = start.copy()
        pose[:3, 3] = (1 - t) * start[:3, 3] + t * end[:3, 3]
        yield pose


def _translation(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def _angle_deg(rotation: np.ndarray) -> float:
    """Angle of a rotation matrix (3, 3), degrees."""
    return float(np.degrees(np.arccos(np.clip((np.trace(rotation) - 1.0) / 2.0, -1.0, 1.0))))
