"""Clutter removal (VGN's protocol, SPEC §13) on the clutter scenes of SPEC §9 and §10.

A scene is composed from the annotated objects as ``datagen run --scenes`` composes it; then,
round after round, one view is rendered (the training cameras about the region on the open
table, a robot's head on a furniture unit) and its depth noised, the policy's best proposal is
executed on the object under its pixel with the others and the support in the world, and an
object that was lifted is removed. The loop stops when the region is empty or after two
consecutive failures (``TrialConfig.failures_to_stop``; a round without a proposal is one).
Each round starts from the scene as composed less the objects removed so far: a failed grasp's
disturbance is not carried over.
"""

from __future__ import annotations

import time

import numpy as np

from gpnet_datagen.datagen.audit import retreat_distance
from gpnet_datagen.datagen.trial import (
    OUTCOMES,
    Choice,
    Protocol,
    TrialView,
    audit_config,
    choose,
)
from gpnet_datagen.render.cameras import sample_camera
from gpnet_datagen.render.depth import RayCastRenderer
from gpnet_datagen.render.views import head_cameras, scene_views
from gpnet_datagen.schemas.config import RunConfig
from gpnet_datagen.schemas.evaluate import TrialConfig, TrialOutcome
from gpnet_datagen.schemas.records import ObjectAnnotation
from gpnet_datagen.schemas.scenes import SceneRecord
from gpnet_datagen.storage.transforms import kinect_noise
from gpnet_datagen.workers.clutter_scene import AnnotatedObjects, build_scene
from gpnet_datagen.workers.hand import HandModel
from gpnet_datagen.workers.lift import LiftSimulator
from gpnet_datagen.workers.proposals import camera_grasps
from gpnet_datagen.workers.scene_grasps import scene_free
from gpnet_datagen.workers.seeding import object_rng, scene_checksum


def without(
    scene: SceneRecord,
    records: list[ObjectAnnotation],
    keep: list[int],
    config: RunConfig,
    hand: HandModel | None,
) -> tuple[SceneRecord, list[ObjectAnnotation]]:
    """The scene with only its objects ``keep`` (indices, in scene order), their grasp flags
    made again without the others (SPEC §9), everything else as it was."""
    kept = [records[k] for k in keep]
    T = scene.T_world_object[keep]
    boxes = scene.support_boxes if len(scene.support_boxes) else None
    free = scene_free(
        kept, T, config.annotation.gripper, scene.support_z, boxes,
        config.furniture.wrist_size, hand,
    )  # fmt: skip
    positive = [
        f.any(axis=-1) & (r.grasps.epsilon >= r.quality_threshold)
        for f, r in zip(free, kept, strict=True)
    ]
    sizes = [len(f) for f in free]
    update = {
        "object_ids": tuple(r.object_id for r in kept),
        "T_world_object": T,
        "grasp_offsets": np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
        "free": np.concatenate(free),
        "positive": np.concatenate(positive),
        "bodies": tuple(scene.bodies[k] for k in keep) if scene.bodies else (),
        "contact_errors": tuple(scene.contact_errors[k] for k in keep) if scene.bodies else (),
    }
    return SceneRecord.model_validate({**scene.model_dump(), **update}), kept


def clutter_round(
    scene: SceneRecord,
    records: list[ObjectAnnotation],
    config: RunConfig,
    trials: TrialConfig,
    seed: int,
    round_index: int,
) -> TrialView:
    """Round ``round_index``'s view of the scene: its camera, the labelled view and the noisy
    depth, seeded by (seed, scene, round)."""
    rng = object_rng(seed, scene_checksum(scene.scene_id), f"clutter/{round_index}")
    if scene.support == "table":
        centre = np.asarray(scene.region_center)
        camera = sample_camera(config.cameras, rng, centre, scene.support_z)
        floor = (scene.support_z, config.render.table_size)
    else:
        camera = head_cameras(scene, config.cameras, config.scenes, config.furniture, seed)(
            1000 + round_index
        )
        floor = (0.0, config.furniture.floor_size)
    view = next(
        scene_views(
            scene, records, lambda _: camera, 1, config.render, RayCastRenderer(),
            scene.scene_id, floor=floor,
        )
    )  # fmt: skip
    depth = kinect_noise(view.depth, rng) if trials.noise else view.depth.copy()
    return TrialView(scene, records, view, depth, camera)


def target_object(seen: TrialView, choice: Choice) -> int | None:
    """Which object (index in the scene) the best proposal's pixel shows; None off them."""
    u, v = choice.proposals.uv[0]
    k = int(seen.view.instance[v, u])
    return k - 1 if k > 0 else None


def clear_scene(
    scene_id: str, object_ids: list[str], objects: AnnotatedObjects, protocol: Protocol
) -> dict:
    """One scene's clutter removal: its objects, the rounds' outcomes, successes, attempts and
    the objects removed (a dict of plain values). It stops when no object is left, after
    ``trials.failures_to_stop`` failures in a row, or after ``trials.max_rounds`` rounds."""
    started = time.perf_counter()
    config, trials, seed, policy = protocol.config, protocol.trials, protocol.seed, protocol.policy
    hand, model = protocol.hand(), protocol.model()
    scene, records = build_scene(scene_id, object_ids, objects, config, seed, hand=hand)
    total = len(records)
    left = list(range(total))
    outcomes: list[TrialOutcome] = []
    failures = 0
    simulators: dict[str, LiftSimulator] = {}
    try:
        for r in range(trials.max_rounds):
            current, current_records = without(scene, records, left, config, hand)
            seen = clutter_round(current, current_records, config, trials, seed, r)
            rng = object_rng(seed, scene_checksum(scene_id), f"clutter/{r}/policy")
            choice = choose(policy, seen, config, trials, rng, r, hand, model)
            outcome: TrialOutcome = "no_proposal"
            target = target_object(seen, choice) if len(choice.proposals) else None
            if target is not None:
                T_camera_grasp = camera_grasps(
                    choice.proposals.first(), seen.depth, seen.camera.intrinsics
                )[0]
                if np.isfinite(T_camera_grasp).all():
                    record = current_records[target]
                    if record.object_id not in simulators:
                        simulators[record.object_id] = LiftSimulator(
                            record.collision.pieces(), config.annotation.gripper,
                            config.annotation.table, audit_config(trials),
                            table_size=config.render.table_size, hand=hand,
                            hand_files=protocol.hand_files,
                        )  # fmt: skip
                    others = [
                        (current_records[j].collision.pieces(), current.T_world_object[j])
                        for j in range(len(current_records))
                        if j != target
                    ]
                    boxes = current.support_boxes if len(current.support_boxes) else None
                    T_world_grasp = seen.camera.T_world_camera @ T_camera_grasp
                    retreat = 0.0
                    if boxes is not None and current.support_headroom is not None:
                        retreat = retreat_distance(
                            T_world_grasp, current.T_world_object[target], record.vertices,
                            boxes, audit_config(trials),
                        )  # fmt: skip
                    result = simulators[record.object_id].run(
                        current.T_world_object[target],
                        T_world_grasp,
                        friction=trials.friction,
                        neighbours=others,
                        support_boxes=boxes,
                        retreat=retreat,
                        width=float(choice.proposals.width[0]),
                    )
                    outcome = OUTCOMES[result.outcome]
            outcomes.append(outcome)
            if outcome == "success":
                left.pop(target)  # type: ignore[arg-type]
                failures = 0
            else:
                failures += 1
            if not left or failures >= trials.failures_to_stop:
                break
    finally:
        for simulator in simulators.values():
            simulator.close()
    successes = sum(o == "success" for o in outcomes)
    return {
        "scene_id": scene_id,
        "objects": total,
        "removed": total - len(left),
        "attempts": len(outcomes),
        "successes": successes,
        "outcomes": outcomes,
        "seconds": time.perf_counter() - started,
    }
