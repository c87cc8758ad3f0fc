"""One simulated grasp trial of the paper's protocol (SPEC §13), on one annotated object.

The object lands at a uniform random place and yaw of the workspace in a stable pose drawn by
its probability, and is settled by the one physics module (the smallest scene of SPEC §9:
one object on the open table); one camera is drawn within the training bounds of §6 about the
workspace centre; the view is rendered and labelled as the dataset would be, and its depth
goes through the Kinect model of §8. The policy sees only the noisy depth and the intrinsics
(the oracle and labels policies also the view's label rows); its best proposal is re-projected
from the noisy depth (SPEC §13) and executed by the lift simulator: pre-grasp 0.15 m back
along the grasp's z, approach, close with at most 5 N per finger, lift.

World frame as SPEC §0: the plane's top at ``annotation.table.top_z``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import trimesh

from gpnet_datagen.render.cameras import Camera, sample_camera
from gpnet_datagen.render.depth import RayCastRenderer
from gpnet_datagen.render.views import scene_views
from gpnet_datagen.schemas.audit import AuditConfig
from gpnet_datagen.schemas.config import RunConfig, SceneConfig
from gpnet_datagen.schemas.evaluate import Policy, TrialConfig, TrialOutcome, TrialResult
from gpnet_datagen.schemas.records import ObjectAnnotation
from gpnet_datagen.schemas.scenes import SceneRecord
from gpnet_datagen.schemas.views import ViewRecord
from gpnet_datagen.storage.transforms import kinect_noise
from gpnet_datagen.workers.clutter_scene import AnnotatedObjects, build_scene
from gpnet_datagen.workers.frames import xyzw_from_matrix
from gpnet_datagen.workers.hand import HandModel
from gpnet_datagen.workers.hand_collision import sweep_hand
from gpnet_datagen.workers.hand_source import HandFiles
from gpnet_datagen.workers.hinge import hinge_frames, object_collisions, table_collisions
from gpnet_datagen.workers.lift import LiftResult, LiftSimulator
from gpnet_datagen.workers.proposals import (
    Model,
    Proposals,
    back_project,
    camera_grasps,
    select_proposals,
)
from gpnet_datagen.workers.seeding import object_rng, scene_checksum

DECILES = 10  # the labels policy's success by ε decile: tenths of [0, 1]

# checkpoint bytes -> a model of workers.proposals.Model
ModelLoader = Callable[[bytes], Model]


@dataclass(frozen=True)
class Protocol:
    """What every trial of one evaluation shares: the run config (the dataset's: annotation,
    cameras, render), the policy, the trials' settings and the seed; with a robot description
    as the gripper, its files; with policy ``model``, the checkpoint's bytes and what loads
    them. Travels to Ray tasks as it is."""

    config: RunConfig
    policy: Policy
    trials: TrialConfig
    seed: int = 0
    hand_files: HandFiles | None = None
    checkpoint: bytes | None = None
    load_model: ModelLoader | None = None

    def hand(self) -> HandModel | None:
        """The robot description's hand (built once per process), None for the box model."""
        from gpnet_datagen.workers.hand_source import hand_from_files

        if self.config.annotation.gripper.hand is None:
            return None
        if self.hand_files is None:
            raise ValueError("the gripper is a robot description but no hand files came along")
        return hand_from_files(self.config.annotation.gripper.hand, self.hand_files)

    def model(self) -> Model | None:
        """The checkpoint's model for policy ``model``; None for the other policies."""
        if self.policy != "model":
            return None
        if self.checkpoint is None or self.load_model is None:
            raise ValueError("policy model needs a checkpoint")
        return self.load_model(self.checkpoint)


@dataclass(frozen=True)
class TrialView:
    """What one trial's camera saw.

    scene : the settled scene (one object); view : the rendered view with its label rows
    (clean depth); depth : (H, W) float32 the policy's input (noisy unless the config says
    not); camera : the view's camera
    """

    scene: SceneRecord
    records: list[ObjectAnnotation]
    view: ViewRecord
    depth: np.ndarray
    camera: Camera

    @property
    def record(self) -> ObjectAnnotation:
        """The first (a single-object trial's only) object."""
        return self.records[0]


def trial_config(config: RunConfig, trials: TrialConfig) -> RunConfig:
    """``config`` with its scenes set to one object arranged on the open table in the
    workspace (the smallest scene)."""
    scenes = SceneConfig(
        count=1, mode="arranged", arranged_objects=(1, 1), region_size=trials.workspace_size
    )
    data = config.model_dump()
    data["scenes"] = scenes.model_dump()
    data["furniture"]["support"] = "table"
    return RunConfig.model_validate({**data, "storage": config.storage})


def trial_view(
    record: ObjectAnnotation,
    trial: int,
    config: RunConfig,
    trials: TrialConfig,
    seed: int,
    hand: HandModel | None = None,
) -> TrialView:
    """Drop, settle, see: trial ``trial`` of ``record`` (``config`` from :func:`trial_config`),
    seeded by (seed, object, trial) alone. Raises :class:`schemas.errors.SceneError` when the
    object does not stay (the trial is then drawn again by the caller with another id)."""
    scene_id = f"{record.object_id}.trial-{trial:04d}"
    objects = AnnotatedObjects(lambda _: record)
    scene, records = build_scene(scene_id, [record.object_id], objects, config, seed, hand=hand)
    rng = object_rng(seed, scene_checksum(scene_id), "trial")
    centre = np.asarray(config.scenes.region_center)
    camera = sample_camera(config.cameras, rng, centre, scene.support_z)
    view = next(
        scene_views(scene, records, lambda _: camera, 1, config.render, RayCastRenderer(), scene_id)
    )
    depth = kinect_noise(view.depth, rng) if trials.noise else view.depth.copy()
    return TrialView(scene, records, view, depth, camera)


@dataclass(frozen=True)
class Choice:
    """A policy's pick: the proposals (best first; empty: none) and, for a label row, its ε."""

    proposals: Proposals
    epsilon: float | None = None


def _rows(view: ViewRecord, index: np.ndarray) -> Proposals:
    labels = view.labels
    return Proposals(
        uv=labels.uv[index].astype(np.int64).reshape(-1, 2),
        q=labels.q[index].astype(np.float64),
        quaternion=labels.quaternion[index].astype(np.float64).reshape(-1, 4),
        width=labels.width[index].astype(np.float64),
    )


def measured(seen: TrialView) -> np.ndarray:
    """Which of the view's label rows (R,) sit on a pixel the noisy depth measured: a row
    whose contact cannot be re-projected from the input (SPEC §13) cannot be executed."""
    u, v = seen.view.labels.uv[:, 0], seen.view.labels.uv[:, 1]
    return seen.depth[v, u] > 0


def oracle_policy(seen: TrialView) -> Choice:
    """The generator's own labels for this view: the positive row of the highest ε (the
    first in (v, u) order among equals) among those on a measured pixel."""
    labels = seen.view.labels
    positive = np.flatnonzero((labels.q == 1) & measured(seen))
    if not len(positive):
        return Choice(_rows(seen.view, positive))
    best = positive[np.argmax(labels.epsilon[positive])]
    return Choice(_rows(seen.view, np.array([best])), float(labels.epsilon[best]))


def labels_policy(seen: TrialView, trial: int, rng: np.random.Generator) -> Choice:
    """A collision-free row (on a measured pixel) of ε decile ``trial % 10`` (0-0.1, ...,
    0.9-1), drawn at random, or of the nearest decile the view has rows in (the lower of two
    as near): across trials, rows spread evenly over ε (positives and negatives alike)."""
    labels = seen.view.labels
    free = np.flatnonzero(labels.collision_free & measured(seen))
    if not len(free):
        return Choice(_rows(seen.view, free))
    decile = epsilon_decile(labels.epsilon[free])
    present = np.unique(decile)
    wanted = trial % DECILES
    nearest = present[np.argmin(np.abs(present - wanted) * 2 + (present > wanted))]
    pick = int(rng.choice(free[decile == nearest]))
    return Choice(_rows(seen.view, np.array([pick])), float(labels.epsilon[pick]))


def epsilon_decile(epsilon: np.ndarray) -> np.ndarray:
    """The ε decile (0-9) of each value, 1.0 in the last."""
    return np.minimum((np.asarray(epsilon) * DECILES).astype(np.int64), DECILES - 1)


def model_policy(seen: TrialView, model: Model, trials: TrialConfig) -> Choice:
    """The model's maps on the noisy depth, through SPEC §13's post-processing; a pixel the
    depth did not measure is no proposal (its contact cannot be re-projected)."""
    q, quaternion, width = model(seen.depth, seen.camera.intrinsics)
    q = np.where(seen.depth > 0, q, 0.0)
    return Choice(
        select_proposals(
            q, quaternion, width, trials.peak_distance, trials.threshold, trials.max_proposals
        )
    )


def random_policy(
    seen: TrialView, config: RunConfig, rng: np.random.Generator, hand: HandModel | None
) -> Choice:
    """The floor: a random object pixel's contact (from the noisy depth), a random closing
    axis into the surface (away from the camera), the widest opening, and a random one of the
    hinge orientations free of the object and the plane (any, where none is free)."""
    mask = (seen.view.instance > 0) & (seen.depth > 0)
    v, u = np.nonzero(mask)
    if not len(v):
        return Choice(
            Proposals(np.zeros((0, 2), np.int64), np.zeros(0), np.zeros((0, 4)), np.zeros(0))
        )
    k = int(rng.integers(len(v)))
    uv = np.array([[u[k], v[k]]])
    index = int(seen.view.instance[v[k], u[k]]) - 1  # the object under the pixel
    record, T_world_object = seen.records[index], seen.scene.T_world_object[index]
    gripper = config.annotation.gripper
    if hand is None:
        width = gripper.opening - 2 * gripper.clearance
    else:
        width = hand.opening_range[1] - 2 * gripper.clearance
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    if axis[2] < 0:  # camera frame: +z looks into the scene, the axis goes into the surface
        axis = -axis
    T_wc = seen.camera.T_world_camera
    contact = back_project(uv, seen.depth, seen.camera.intrinsics)[0]
    T_object_camera = np.linalg.inv(T_world_object) @ T_wc
    centre = (T_object_camera @ np.append(contact + 0.5 * width * axis, 1.0))[:3]
    axis_object = T_object_camera[:3, :3] @ axis
    frames = hinge_frames(centre[None], axis_object[None], gripper.num_hinge_steps)
    mesh = trimesh.Trimesh(record.vertices, record.faces, process=False)
    swept = None if hand is None else sweep_hand(hand, np.array([width]), gripper)
    blocked = object_collisions(mesh, frames, gripper, swept=swept)[0]
    blocked |= table_collisions(frames, T_world_object[None], gripper, seen.scene.support_z, swept)[
        0, 0
    ]
    free = np.flatnonzero(~blocked)
    h = int(rng.choice(free)) if len(free) else int(rng.integers(len(blocked)))
    R_camera_grasp = np.linalg.inv(T_object_camera)[:3, :3] @ frames[0, h, :3, :3]
    x, y, z, w = xyzw_from_matrix(R_camera_grasp)
    return Choice(Proposals(uv, np.ones(1), np.array([[w, x, y, z]]), np.array([width])))


def choose(
    policy: Policy,
    seen: TrialView,
    config: RunConfig,
    trials: TrialConfig,
    rng: np.random.Generator,
    index: int,
    hand: HandModel | None = None,
    model: Model | None = None,
) -> Choice:
    """The pick of ``policy`` on trial (or clutter round) ``index``'s view."""
    if policy == "oracle":
        return oracle_policy(seen)
    if policy == "labels":
        return labels_policy(seen, index, rng)
    if policy == "random":
        return random_policy(seen, config, rng, hand)
    if model is None:
        raise ValueError("policy model needs a model")
    return model_policy(seen, model, trials)


# the lift simulator's outcomes as the trials name them
OUTCOMES: dict[str, TrialOutcome] = {
    "lifted": "success",
    "approach_contact": "collision",
    "pregrasp_contact": "collision",
    "dropped": "slipped",
    "not_lifted": "missed",
    "unstable_pose": "missed",
}


def audit_config(trials: TrialConfig) -> AuditConfig:
    """The lift simulator's settings for the paper's protocol."""
    return AuditConfig(
        object_mass=trials.object_mass,
        friction=trials.friction,
        grip_force=trials.grip_force,
        pregrasp_distance=trials.pregrasp_distance,
        lift_height=trials.lift_height,
        success_rise=trials.success_rise,
        fail_on_approach_contact=True,
        # the object was settled by the same physics: small drift between the two worlds is
        # not the policy's doing, so the grasp follows it (SPEC §13 executes on the image)
        settle_tolerance=0.05,
        settle_turn_deg=45.0,
    )


def execute(
    seen: TrialView,
    choice: Choice,
    simulator: LiftSimulator,
    trials: TrialConfig,
) -> tuple[TrialOutcome, LiftResult | None, np.ndarray | None]:
    """The best proposal, re-projected from the noisy depth and lifted: the outcome, the lift
    simulator's result and T_world_grasp (None where there was nothing to execute)."""
    if not len(choice.proposals):
        return "no_proposal", None, None
    best = choice.proposals.first()
    T_camera_grasp = camera_grasps(best, seen.depth, seen.camera.intrinsics)[0]
    if not np.isfinite(T_camera_grasp).all():
        return "no_proposal", None, None
    T_world_grasp = seen.camera.T_world_camera @ T_camera_grasp
    result = simulator.run(
        seen.scene.T_world_object[0], T_world_grasp, friction=trials.friction,
        width=float(best.width[0]),
    )  # fmt: skip
    return OUTCOMES[result.outcome], result, T_world_grasp


def run_trials(
    record: ObjectAnnotation,
    protocol: Protocol,
    on_trial: Callable[[TrialView, Choice, TrialResult], None] | None = None,
) -> list[TrialResult]:
    """``protocol.trials.trials`` trials of ``record`` with the protocol's policy, each seeded
    by (seed, object, trial) alone (any worker, any order: the same results). ``on_trial``
    (optional) sees each trial's view, choice and result (the report's pictures). With a robot
    description as the gripper, the labels and the lift both use its hand."""
    from gpnet_datagen.schemas.errors import SceneError

    trials, seed, policy = protocol.trials, protocol.seed, protocol.policy
    config = trial_config(protocol.config, trials)
    hand, model = protocol.hand(), protocol.model()
    results = []
    with LiftSimulator(
        record.collision.pieces(), config.annotation.gripper, config.annotation.table,
        audit_config(trials), hand=hand, hand_files=protocol.hand_files,
    ) as simulator:  # fmt: skip
        for t in range(trials.trials):
            start = time.perf_counter()
            rng = object_rng(seed, record.checksum, f"trial/{t}/policy")
            seen = None
            for attempt in range(trials.drops):  # an object that does not stay: dropped again
                try:
                    seen = trial_view(
                        record, t + attempt * trials.trials, config, trials, seed, hand
                    )
                    break
                except SceneError:
                    continue
            if seen is None:
                raise SceneError(
                    f"{record.object_id}: no drop of trial {t} stayed in {trials.drops} tries"
                )
            choice = choose(policy, seen, config, trials, rng, t, hand, model)
            outcome, lift, _ = execute(seen, choice, simulator, trials)
            executed = len(choice.proposals) > 0 and outcome != "no_proposal"
            result = TrialResult(
                object_id=record.object_id,
                trial=t,
                policy=policy,
                outcome=outcome,
                q=float(choice.proposals.q[0]) if executed else None,
                epsilon=choice.epsilon if executed else None,
                width=float(choice.proposals.width[0]) if executed else None,
                rise=lift.rise if lift is not None else 0.0,
                seconds=time.perf_counter() - start,
            )
            if on_trial is not None:
                on_trial(seen, choice, result)
            results.append(result)
    return results
