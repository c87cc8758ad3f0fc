"""``datagen audit``: replay sampled label rows as pybullet lift tests.

Rows are drawn per stratum (positives; collision-free negatives, ε below δ; colliding
negatives) with a seeded generator: first a (object, stable pose, grasp) uniformly among those
of the stratum that have rows, then one of its rows. Rows of one grasp in one pose are nearly
the same physical test, so drawing pairs first keeps the trials apart.

Each row becomes a grasp in the world: the object in the row's stable pose, the grasp centre
from the grasp table, and the orientation the row stores (camera frame) turned into the world
by the view's camera pose. A scene's row lifts its object where the scene settled it, with the
scene's other objects in place as free bodies (SPEC §9); its pairs are (scene, object, grasp).

A store whose gripper is a robot description's hand (SPEC §12) is audited with that hand: its
URDF and meshes are read here, from where the store's config names them, and must be the
description the store was made with (its sha256); they travel to the workers as bytes.
"""

from __future__ import annotations

import hashlib
import math
import multiprocessing
import time
import zlib
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from gpnet_datagen.datagen.collision_pieces import exact_collision
from gpnet_datagen.schemas.audit import (
    STRATA,
    AuditConfig,
    AuditReport,
    CalibrationBin,
    StratumResult,
    Trial,
)
from gpnet_datagen.schemas.config import ForceClosureConfig, GripperConfig
from gpnet_datagen.schemas.errors import MeshError
from gpnet_datagen.storage.layout import FLOAT_COLUMNS, INT_COLUMNS, LABEL_FLOATS, LABEL_INTS
from gpnet_datagen.storage.reader import Dataset, open_dataset, unpack_rows
from gpnet_datagen.storage.records import object_record, scene_records
from gpnet_datagen.storage.store import open_store, read
from gpnet_datagen.workers.frames import matrix_from_wxyz
from gpnet_datagen.workers.hands.hand_source import HandFiles, hand_from_files, read_hand_files
from gpnet_datagen.workers.hands.urdf import DescriptionError
from gpnet_datagen.workers.physics.lift import LiftSimulator

Z95 = 1.959963984540054


def wilson_interval(successes: int, trials: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % for the default ``z``)."""
    if trials <= 0:
        raise ValueError("the Wilson interval needs at least one trial")
    p = successes / trials
    z2 = z * z
    centre = (p + z2 / (2 * trials)) / (1 + z2 / trials)
    half = z / (1 + z2 / trials) * math.sqrt(p * (1 - p) / trials + z2 / (4 * trials * trials))
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass(frozen=True)
class _Rows:
    """Every label row of the store, (R,) each: group number (objects, then scenes, as the
    dataset orders them), view, row within the view, stable pose, the row's object's instance,
    grasp id and stratum (an index into ``STRATA``)."""

    objects: np.ndarray
    views: np.ndarray
    rows: np.ndarray
    poses: np.ndarray
    instances: np.ndarray
    grasps: np.ndarray
    strata: np.ndarray


def _groups(dataset: Dataset) -> list[tuple[str, Any]]:
    """(id, scene group) of every object's scenes, then every clutter scene, in the
    dataset's order."""
    return [(c.id, dataset.scene_group(c.id)) for c in dataset.objects + dataset.scenes]


def _all_rows(dataset: Dataset) -> _Rows:
    q_col, free_col = FLOAT_COLUMNS.index("q"), FLOAT_COLUMNS.index("collision_free")
    grasp_col, index_col = INT_COLUMNS.index("grasp_id"), INT_COLUMNS.index("object_index")
    parts: list[tuple[np.ndarray, ...]] = []
    for k, (_, group) in enumerate(_groups(dataset)):
        offsets = read(group, "labels/offsets")
        floats = read(group, LABEL_FLOATS)
        ints = read(group, LABEL_INTS)
        views = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
        within = np.arange(len(floats)) - offsets[views]
        poses = read(group, "views/pose_index")[views]
        strata = np.where(floats[:, q_col] > 0.5, 0, np.where(floats[:, free_col] > 0.5, 1, 2))
        parts.append(
            (
                np.full(len(floats), k),
                views,
                within,
                poses,
                ints[:, index_col],
                ints[:, grasp_col],
                strata,
            )
        )
    if not parts:
        return _Rows(*(np.zeros(0, np.int64) for _ in range(7)))
    return _Rows(*(np.concatenate(column).astype(np.int64) for column in zip(*parts, strict=True)))


def sample_rows(dataset: Dataset, sample: int, seed: int) -> list[tuple[int, int, int, int]]:
    """``sample`` rows split evenly over the strata: (group number, view, row, stratum); the
    group numbers count objects (``dataset.objects``), then scenes (``dataset.scenes``).

    Within a stratum, distinct (object, pose, grasp) pairs, or (scene, object, grasp), are
    drawn without replacement and one row of each; a stratum with fewer pairs than its share
    gives all it has. Sorted by group, view and row.
    """
    rows = _all_rows(dataset)
    rng = np.random.default_rng(seed)
    shares = [sample // len(STRATA) + (s < sample % len(STRATA)) for s in range(len(STRATA))]
    chosen = []
    for s, share in enumerate(shares):
        members = np.flatnonzero(rows.strata == s)
        keys = np.stack([rows.objects, rows.poses, rows.instances, rows.grasps], axis=1)[members]
        _, pair, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
        pair = pair.ravel()
        picked = rng.choice(len(counts), size=min(share, len(counts)), replace=False)
        order = np.argsort(pair, kind="stable")  # members grouped by pair
        starts = np.concatenate([[0], np.cumsum(counts)])
        offsets = (rng.random(len(picked)) * counts[picked]).astype(np.int64)
        chosen.append(members[order[starts[picked] + offsets]])
    index = np.concatenate(chosen) if chosen else np.zeros(0, np.int64)
    index = index[np.lexsort((rows.rows[index], rows.views[index], rows.objects[index]))]
    return [
        (int(rows.objects[i]), int(rows.views[i]), int(rows.rows[i]), int(rows.strata[i]))
        for i in index
    ]


def row_grasp(
    record_contacts: np.ndarray,
    T_world_object: np.ndarray,
    T_world_camera: np.ndarray,
    quaternion_wxyz: np.ndarray,
) -> np.ndarray:
    """(4, 4) T_world_grasp of a label row.

    record_contacts : (2, 3) the grasp's contacts in the object frame; their midpoint is the
    grasp centre. quaternion_wxyz : (4,) the row's orientation in the camera frame.
    """
    T = np.eye(4)
    T[:3, :3] = T_world_camera[:3, :3] @ matrix_from_wxyz(quaternion_wxyz)
    centre = np.append(record_contacts.mean(axis=0), 1.0)
    T[:3, 3] = (T_world_object @ centre)[:3]
    return T


def retreat_distance(
    T_world_grasp: np.ndarray,
    T_world_object: np.ndarray,
    vertices: np.ndarray,
    boxes: np.ndarray,
    config: AuditConfig,
) -> float:
    """How far a grasp under a board takes the object back along its approach before the
    lift: until the object's bounding sphere clears the unit's front (the largest x of its
    boxes; SPEC §10 units face +x), at least ``config.pregrasp_distance`` and at most
    ``config.retreat_max``; the pre-grasp distance alone when the retreat does not point out
    of the front by more than ``config.retreat_front`` (a cosine)."""
    back = -T_world_grasp[:3, 2]  # world direction of the retreat
    if back[0] <= config.retreat_front:
        return float(config.pregrasp_distance)
    radius = float(np.linalg.norm(vertices, axis=1).max())
    needed = (float(boxes[:, 1, 0].max()) + radius - T_world_object[0, 3]) / back[0]
    return float(np.clip(needed, config.pregrasp_distance, config.retreat_max))


def trial_friction(
    config: AuditConfig,
    labels: ForceClosureConfig,
    seed: int,
    object_id: str,
    view: int,
    row: int,
) -> float:
    """The object's friction in one trial: the config's, or with ``friction: sampled`` a draw
    from the labels' own μ ~ N(mean, sigma) clipped at 0, seeded by the trial alone."""
    if config.friction != "sampled":
        return float(config.friction)
    tag = zlib.crc32(object_id.encode())
    rng = np.random.default_rng([seed, tag, view, row])
    return max(0.0, float(rng.normal(labels.friction_mean, labels.friction_sigma)))


def hand_files_for(gripper: GripperConfig, url: str) -> HandFiles | None:
    """The files of a store's hand (None for the box model), read where ``gripper.hand``
    names them; ValueError when they cannot be read or are not the description the store was
    made with (its recorded ``urdf_sha256``; a store that records none is taken as it is)."""
    if gripper.hand is None:
        return None
    try:
        files = read_hand_files(gripper.hand)
    except DescriptionError as err:
        raise ValueError(f"{url}: its gripper's hand cannot be read: {err}") from None
    recorded = gripper.hand.urdf_sha256
    found = hashlib.sha256(files.urdf).hexdigest()
    if recorded is not None and found != recorded:
        raise ValueError(
            f"{url} was labelled with gripper URDF sha256 {recorded[:12]}, but {files.location} "
            f"is {found[:12]} (another description): audit with the URDF the store was made with"
        )
    return files


def _audit_group(
    url: str,
    group_id: str,
    picks: list[tuple[int, int, int]],
    config: AuditConfig,
    seed: int = 0,
    storage_options: dict[str, Any] | None = None,
    collision_cache: str | None = None,
    hand_files: HandFiles | None = None,
) -> tuple[dict[str, str], list[Trial]]:
    """Lift-test rows ``picks`` (view, row, stratum) of one scene group's views (an object's
    scenes, or a clutter scene); (collision model per object, trials). Each row's object is
    placed as its view's scene places it, beside the scene's other objects and on its
    support. Pieces a run deferred are made here once, through the store's own collision
    cache and ``collision_cache`` (a shared one), and kept there. A hand gripper is built
    from ``hand_files`` (:func:`hand_files_for`)."""
    dataset = open_dataset(url, **(storage_options or {}))
    run_config = dataset.manifest.config
    gripper = run_config.annotation.gripper
    hand = None
    if gripper.hand is not None:
        if hand_files is None:
            raise ValueError(f"{url}: its gripper is a hand, and its files were not given")
        hand = hand_from_files(gripper.hand, hand_files)
    group = dataset.scene_group(group_id)
    scenes = scene_records(group)
    records = {
        oid: object_record(dataset.object_group(oid))
        for oid in sorted({oid for scene in scenes for oid in scene.object_ids})
    }
    caches = [open_store(url, **(storage_options or {}))]
    if collision_cache is not None:
        caches.append(
            open_store(collision_cache, **run_config.storage.options_for(collision_cache))
        )
    bodies, inexact = {}, {}
    for oid, record in records.items():
        try:
            bodies[oid] = exact_collision(record, run_config.annotation.collision, caches)
        except MeshError as err:  # a deferred body past the bound: its rows cannot be replayed
            inexact[oid] = str(err.reason)
    offsets = read(group, "labels/offsets")
    poses = read(group, "views/pose_index")
    scene_index = read(group, "views/scene_index")
    cameras = read(group, "views/T_world_camera")
    simulators: dict[int, LiftSimulator] = {}
    trials = []
    try:
        for view, row, stratum in picks:
            at = int(offsets[view]) + row
            labels = unpack_rows(
                read(group, LABEL_INTS, slice(at, at + 1)),
                read(group, LABEL_FLOATS, slice(at, at + 1)),
            )
            grasp_id, pose = int(labels["grasp_id"][0]), int(poses[view])
            k = int(labels["object_index"][0])
            scene = scenes[int(scene_index[view])]
            if any(oid in inexact for oid in scene.object_ids):
                continue
            record = records[scene.object_ids[k - 1]]
            T_world_object = scene.T_world_object[k - 1]
            neighbours = [
                (bodies[other].pieces(), scene.T_world_object[j])
                for j, other in enumerate(scene.object_ids)
                if j != k - 1
            ]
            key = k  # one simulator per instance, as its pybullet world keeps state
            if key not in simulators:
                simulators[key] = LiftSimulator(
                    bodies[record.object_id].pieces(),
                    gripper,
                    run_config.annotation.table,
                    config,
                    run_config.render.table_size,
                    hand,
                    hand_files,
                )
            T_world_grasp = row_grasp(
                record.grasps.contacts[grasp_id],
                T_world_object,
                cameras[view],
                labels["quaternion"][0],
            )
            friction = trial_friction(
                config, run_config.annotation.force_closure, seed, group_id, view, row
            )
            boxes, retreat = None, 0.0
            if scene.support != "table":
                boxes = scene.support_boxes
                if scene.support_headroom is not None:
                    retreat = retreat_distance(
                        T_world_grasp, T_world_object, record.vertices, boxes, config
                    )
            width = float(record.grasps.widths[grasp_id])
            result = simulators[key].run(
                T_world_object, T_world_grasp, friction, neighbours, boxes, retreat, width
            )
            trials.append(
                Trial(
                    object_id=record.object_id,
                    view=view,
                    row=row,
                    grasp_id=grasp_id,
                    pose_index=pose,
                    scene_id=None if scene.mode == "single" else group_id,
                    object_index=k,
                    stratum=STRATA[stratum],
                    epsilon=float(labels["epsilon"][0]),
                    outcome=result.outcome,
                    success=result.success,
                    rise=result.rise,
                    approach_contact=result.approach_contact,
                    turn_deg=result.turn_deg,
                    friction=friction,
                )
            )
    finally:
        for simulator in simulators.values():
            simulator.close()
    models = {oid: table.method for oid, table in bodies.items()}
    return models | inexact, trials


def run_audit(
    url: str,
    sample: int,
    seed: int = 0,
    config: AuditConfig | None = None,
    workers: int = 1,
    progress: bool = False,
    storage_options: dict[str, Any] | None = None,
    collision_cache: str | None = None,
) -> AuditReport:
    """Lift-test ``sample`` stratified rows of the store at ``url`` (opened with
    ``storage_options``, in every worker too).

    ``workers`` processes share the objects; the report does not depend on how many.
    Raises ValueError when the store has no label rows, or when its gripper is a hand whose
    description cannot be read here or is not the one it was made with.
    """
    config = config or AuditConfig()
    options = storage_options or {}
    started = time.perf_counter()
    dataset = open_dataset(url, **options)
    chosen = sample_rows(dataset, sample, seed)
    if not chosen:
        raise ValueError(f"{url} has no label rows to audit")
    hand_files = hand_files_for(dataset.manifest.config.annotation.gripper, str(url))
    ids = [gid for gid, _ in _groups(dataset)]
    by_object: dict[int, list[tuple[int, int, int]]] = {}
    for obj, view, row, stratum in chosen:
        by_object.setdefault(obj, []).append((view, row, stratum))
    bar = _progress(len(chosen), progress)
    results: dict[int, tuple[dict[str, str], list[Trial]]] = {}

    def arguments(k: int) -> tuple:
        return (str(url), ids[k], by_object[k], config, seed, options, collision_cache, hand_files)

    if workers <= 1:
        for k, picks in by_object.items():
            results[k] = _audit_group(*arguments(k))
            bar.update(len(picks))
    else:
        context = multiprocessing.get_context("spawn")  # no fork of zarr's I/O thread
        with ProcessPoolExecutor(workers, mp_context=context) as pool:
            futures = {k: pool.submit(_audit_group, *arguments(k)) for k in by_object}
            for k, future in futures.items():
                results[k] = future.result()
                bar.update(len(by_object[k]))
    bar.close()
    trials = [t for object_id in by_object for t in results[object_id][1]]
    models = {k: v for object_id in by_object for k, v in results[object_id][0].items()}
    calibration = calibrate(trials)
    return AuditReport(
        store=str(url),
        config_digest=dataset.manifest.config_digest,
        seed=seed,
        sample=sample,
        audit=config,
        strata=summarise(trials),
        calibration=calibration,
        calibration_error=calibration_error(calibration),
        collision_models=dict(sorted(models.items())),
        unstable_poses=sum(t.outcome == "unstable_pose" for t in trials),
        trials=trials,
        seconds=time.perf_counter() - started,
    )


def summarise(trials: list[Trial]) -> list[StratumResult]:
    """Success rate and Wilson 95 % interval per stratum, in the order of ``STRATA``.

    Trials whose object did not hold its pose on its own (``unstable_pose``) are counted but
    not judged.
    """
    out = []
    for stratum in STRATA:
        mine = [t for t in trials if t.stratum == stratum]
        judged = [t for t in mine if t.outcome != "unstable_pose"]
        wins = sum(t.success for t in judged)
        outcomes: dict[str, int] = {}
        for t in mine:
            outcomes[t.outcome] = outcomes.get(t.outcome, 0) + 1
        low, high = wilson_interval(wins, len(judged)) if judged else (None, None)
        out.append(
            StratumResult(
                stratum=stratum,
                trials=len(mine),
                judged=len(judged),
                successes=wins,
                rate=wins / len(judged) if judged else None,
                ci_low=low,
                ci_high=high,
                approach_contacts=sum(t.approach_contact for t in mine),
                outcomes=dict(sorted(outcomes.items())),
            )
        )
    return out


def calibrate(trials: list[Trial], bins: int = 10) -> list[CalibrationBin]:
    """Lift success per ε bin over the judged collision-free trials (positives and free
    negatives), with each bin's mean ε; the last bin includes ε = 1."""
    free = [t for t in trials if t.stratum != "colliding_negative" and t.outcome != "unstable_pose"]
    epsilon = np.array([t.epsilon for t in free])
    success = np.array([t.success for t in free], dtype=bool)
    which = np.minimum((epsilon * bins).astype(int), bins - 1)
    out = []
    for k in range(bins):
        mine = which == k
        n, wins = int(mine.sum()), int(success[mine].sum())
        out.append(
            CalibrationBin(
                low=k / bins,
                high=(k + 1) / bins,
                trials=n,
                successes=wins,
                rate=wins / n if n else None,
                mean_epsilon=float(epsilon[mine].mean()) if n else None,
            )
        )
    return out


def calibration_error(bins: list[CalibrationBin]) -> float | None:
    """Mean over the judged collision-free trials of |lift rate - mean ε| of their bin."""
    filled = [b for b in bins if b.trials and b.rate is not None and b.mean_epsilon is not None]
    total = sum(b.trials for b in filled)
    if not total:
        return None
    return sum(b.trials * abs(b.rate - b.mean_epsilon) for b in filled) / total  # type: ignore[operator]


def stratum_texts(result: StratumResult) -> tuple[str, str, str]:
    """A stratum's rate, 95 % interval and outcome counts as short texts ("-" when unjudged)."""
    rate = "-" if result.rate is None else f"{100 * result.rate:.1f}%"
    interval = (
        "-"
        if result.ci_low is None or result.ci_high is None
        else f"{100 * result.ci_low:.1f}-{100 * result.ci_high:.1f}%"
    )
    outcomes = ", ".join(f"{k} {v}" for k, v in result.outcomes.items())
    return rate, interval, outcomes


def format_table(report: AuditReport) -> str:
    """The per-stratum table and success against ε, as plain text."""
    lines = [
        f"{'stratum':<20}{'judged':>7}{'lifted':>8}{'rate':>8}   {'95 % CI':<13}"
        f"{'touched':>8}   outcomes"
    ]
    for s in report.strata:
        rate, ci, outcomes = stratum_texts(s)
        lines.append(
            f"{s.stratum:<20}{s.judged:>7}{s.successes:>8}{rate:>8}   {ci:<13}"
            f"{s.approach_contacts:>8}   {outcomes}"
        )
    lines.append("(touched: the gripper met the object on its approach)")
    lines.append(
        f"{report.unstable_poses} of {len(report.trials)} trials in poses that did not hold "
        "on their own (unstable_pose, not judged)"
    )
    friction = report.audit.friction
    lines.append(
        "lift success against ε (collision-free rows; friction "
        + ("drawn per trial as the labels draw it" if friction == "sampled" else f"{friction}")
        + "):"
    )
    for b in report.calibration:
        if b.trials:
            lines.append(
                f"  ε {b.low:.1f}-{b.high:.1f}  {b.successes:>4}/{b.trials:<4} {b.rate:.0%}"
                f"   mean ε {b.mean_epsilon:.2f}"
            )
    if report.calibration_error is not None:
        lines.append(f"calibration error (mean |lift rate - ε|): {report.calibration_error:.3f}")
    return "\n".join(lines)


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(total: int, show: bool):
    if not show:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, unit="grasp", desc="audit")
