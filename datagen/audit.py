"""``datagen audit``: replay sampled label rows as pybullet lift tests.

Rows are drawn per stratum (positives; collision-free negatives, ε below δ; colliding
negatives), uniformly over the store's rows, with a seeded generator. Each row becomes a grasp
in the world: the object in the row's stable pose, the grasp centre from the grasp table, and
the orientation the row stores (camera frame) turned into the world by the view's camera pose.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from schemas.audit import (
    STRATA,
    AuditConfig,
    AuditReport,
    CalibrationBin,
    StratumResult,
    Trial,
)
from storage.layout import FLOAT_COLUMNS, INT_COLUMNS
from storage.reader import Dataset, open_dataset
from storage.records import object_record
from storage.store import read
from workers.lift import LiftSimulator, collision_model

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
    """Every label row of the store: object number, view, row within the view, stratum."""

    objects: np.ndarray
    views: np.ndarray
    rows: np.ndarray
    strata: np.ndarray


def _all_rows(dataset: Dataset) -> _Rows:
    q_col, free_col = FLOAT_COLUMNS.index("q"), FLOAT_COLUMNS.index("collision_free")
    parts: list[tuple[np.ndarray, ...]] = []
    for k, commit in enumerate(dataset.objects):
        group = dataset.object_group(commit.object_id)
        offsets = read(group, "labels/offsets")
        floats = read(group, "labels/floats")
        views = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
        within = np.arange(len(floats)) - offsets[views]
        strata = np.where(
            floats[:, q_col] > 0.5, 0, np.where(floats[:, free_col] > 0.5, 1, 2)
        ).astype(np.int8)
        parts.append((np.full(len(floats), k, np.int32), views, within, strata))
    if not parts:
        empty = np.zeros(0, np.int64)
        return _Rows(empty, empty, empty, empty.astype(np.int8))
    return _Rows(*(np.concatenate(column) for column in zip(*parts, strict=True)))


def sample_rows(dataset: Dataset, sample: int, seed: int) -> list[tuple[int, int, int, int]]:
    """``sample`` rows split evenly over the strata: (object number, view, row, stratum).

    A stratum with fewer rows than its share gives all it has. Sorted by object, so that one
    object's convex pieces are built once.
    """
    rows = _all_rows(dataset)
    rng = np.random.default_rng(seed)
    shares = [sample // len(STRATA) + (s < sample % len(STRATA)) for s in range(len(STRATA))]
    chosen = []
    for s, share in enumerate(shares):
        members = np.flatnonzero(rows.strata == s)
        pick = rng.choice(members, size=min(share, len(members)), replace=False)
        chosen.append(np.sort(pick))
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
    R_camera_grasp = Rotation.from_quat(np.asarray(quaternion_wxyz)[[1, 2, 3, 0]]).as_matrix()
    T = np.eye(4)
    T[:3, :3] = T_world_camera[:3, :3] @ R_camera_grasp
    centre = np.append(record_contacts.mean(axis=0), 1.0)
    T[:3, 3] = (T_world_object @ centre)[:3]
    return T


def run_audit(
    url: str,
    sample: int,
    seed: int = 0,
    config: AuditConfig | None = None,
    progress: bool = False,
) -> AuditReport:
    """Lift-test ``sample`` stratified rows of the store at ``url``."""
    config = config or AuditConfig()
    started = time.perf_counter()
    dataset = open_dataset(url)
    run_config = dataset.manifest.config
    gripper, table = run_config.annotation.gripper, run_config.annotation.table
    chosen = sample_rows(dataset, sample, seed)
    grasp_col = INT_COLUMNS.index("grasp_id")
    eps_col = FLOAT_COLUMNS.index("epsilon")
    trials: list[Trial] = []
    models: dict[str, str] = {}
    bar = _progress(len(chosen), progress)
    for k in sorted({obj for obj, *_ in chosen}):
        object_id = dataset.objects[k].object_id
        group = dataset.object_group(object_id)
        record = object_record(group)
        offsets = read(group, "labels/offsets")
        poses = read(group, "views/pose_index")
        cameras = read(group, "views/T_world_camera")
        model = collision_model(record, run_config.annotation.mesh, config)
        models[object_id] = model.method
        with LiftSimulator(model.pieces, gripper, table, config) as simulator:
            for obj, view, row, stratum in chosen:
                if obj != k:
                    continue
                at = int(offsets[view]) + row
                ints = read(group, "labels/ints", slice(at, at + 1))[0]
                floats = read(group, "labels/floats", slice(at, at + 1))[0]
                grasp_id = int(ints[grasp_col])
                pose = int(poses[view])
                T_world_object = record.stable_poses.transforms[pose]
                T_world_grasp = row_grasp(
                    record.grasps.contacts[grasp_id], T_world_object, cameras[view], floats[3:7]
                )
                result = simulator.run(T_world_object, T_world_grasp)
                trials.append(
                    Trial(
                        object_id=object_id,
                        view=view,
                        row=row,
                        grasp_id=grasp_id,
                        pose_index=pose,
                        stratum=STRATA[stratum],
                        epsilon=float(floats[eps_col]),
                        outcome=result.outcome,
                        success=result.success,
                        rise=result.rise,
                        approach_contact=result.approach_contact,
                    )
                )
                bar.update(1)
    bar.close()
    return AuditReport(
        store=str(url),
        config_digest=dataset.manifest.config_digest,
        seed=seed,
        sample=sample,
        audit=config,
        strata=summarise(trials),
        calibration=calibrate(trials),
        collision_models=models,
        trials=trials,
        seconds=time.perf_counter() - started,
    )


def summarise(trials: list[Trial]) -> list[StratumResult]:
    """Success rate and Wilson 95 % interval per stratum, in the order of ``STRATA``."""
    out = []
    for stratum in STRATA:
        mine = [t for t in trials if t.stratum == stratum]
        wins = sum(t.success for t in mine)
        outcomes: dict[str, int] = {}
        for t in mine:
            outcomes[t.outcome] = outcomes.get(t.outcome, 0) + 1
        low, high = wilson_interval(wins, len(mine)) if mine else (None, None)
        out.append(
            StratumResult(
                stratum=stratum,
                trials=len(mine),
                successes=wins,
                rate=wins / len(mine) if mine else None,
                ci_low=low,
                ci_high=high,
                outcomes=dict(sorted(outcomes.items())),
            )
        )
    return out


def calibrate(trials: list[Trial], bins: int = 10) -> list[CalibrationBin]:
    """Lift success per ε bin over the collision-free trials (positives and free negatives)."""
    free = [t for t in trials if t.stratum != "colliding_negative"]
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
            )
        )
    return out


def format_table(report: AuditReport) -> str:
    """The per-stratum table as plain text."""
    lines = [f"{'stratum':<20}{'trials':>7}{'lifted':>8}{'rate':>8}   95 % CI      outcomes"]
    for s in report.strata:
        rate = "-" if s.rate is None else f"{100 * s.rate:.1f}%"
        ci = (
            "-"
            if s.ci_low is None or s.ci_high is None
            else f"{100 * s.ci_low:.1f}-{100 * s.ci_high:.1f}%"
        )
        outcomes = ", ".join(f"{k} {v}" for k, v in s.outcomes.items())
        lines.append(f"{s.stratum:<20}{s.trials:>7}{s.successes:>8}{rate:>8}   {ci:<12} {outcomes}")
    lines.append("lift success against ε (collision-free rows):")
    for b in report.calibration:
        if b.trials:
            lines.append(
                f"  ε {b.low:.1f}-{b.high:.1f}  {b.successes:>4}/{b.trials:<4} {b.rate:.0%}"
            )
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
