"""Checking a store: every committed object and view against the schemas and the commits."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from pydantic import ValidationError

from gpnet_datagen.schemas.manifest import ObjectCommit
from gpnet_datagen.storage.layout import COMMITS, DEPTH_UNIT, commit_key, is_commit_key, object_path
from gpnet_datagen.storage.reader import read_commits, unpack_rows
from gpnet_datagen.storage.records import object_record, view_record
from gpnet_datagen.storage.store import list_prefix, open_store, read
from gpnet_datagen.storage.writer import read_manifest, scalars_digest


@dataclass(frozen=True)
class Problem:
    """One bad record: the object, the view (``None`` for the object itself) and what."""

    object_id: str
    view: int | None
    message: str

    def __str__(self) -> str:
        where = self.object_id if self.view is None else f"{self.object_id} view {self.view}"
        return f"{where}: {self.message}"


def validate_store(url: str | Path, **storage_options: Any) -> list[Problem]:
    """Every problem found in the store at ``url``; an empty list means it is sound."""
    try:
        store = open_store(url, read_only=True, **storage_options)
        manifest = read_manifest(store)
    except FileNotFoundError:
        return [Problem("<store>", None, "no run manifest: the store does not exist")]
    except (ValidationError, ValueError) as err:
        return [Problem("<store>", None, f"run manifest does not validate: {err}")]
    if manifest is None:
        return [Problem("<store>", None, "no run manifest: not a gpnet-datagen store")]
    problems: list[Problem] = []
    commits = read_commits(store)
    readable = {commit_key(c.object_id) for c in commits}
    for key in list_prefix(store, f"{COMMITS}/"):
        if is_commit_key(key) and key not in readable:
            # commits are written in one operation: this one is damaged
            oid = key.split("/")[1]
            problems.append(Problem(oid, None, f"{key} does not parse as a commit record"))
    # SPEC §7a with the stored depth's rounding (half a step) and float32 depths
    tolerance = manifest.config.render.visibility_tolerance + DEPTH_UNIT / 2 + 1e-5
    for commit in commits:
        if commit.status == "ok":
            problems += _check_object(store, commit, tolerance)
    return problems


def _check_object(store: Any, commit: ObjectCommit, tolerance: float) -> list[Problem]:
    oid = commit.object_id
    try:
        group = zarr.open_group(store, path=object_path(oid), mode="r")
    except (FileNotFoundError, KeyError, ValueError) as err:
        return [Problem(oid, None, f"committed but its group cannot be opened: {err}")]
    problems = _check_views(oid, group, commit, tolerance)
    for name, expected in commit.arrays.items():
        if name in ("views/depth", "views/instance"):
            continue  # read view by view above
        try:
            data = read(group, name)
        except Exception as err:  # zarr raises codec-specific errors for corrupt chunks
            problems.append(Problem(oid, None, f"{name}: cannot be read ({_brief(err)})"))
            continue
        problems += _compare(oid, None, name, data, expected)
    stored: Any = group.attrs.get("record", {})
    if scalars_digest(dict(stored)) != commit.record_sha256:
        problems.append(Problem(oid, None, "record attributes differ from their commit"))
    if not any(p.view is None for p in problems):
        try:
            record = object_record(group)
        except (ValidationError, KeyError, ValueError) as err:
            problems.append(Problem(oid, None, f"object record: {_brief(err)}"))
        else:
            if (
                len(record.grasps) != commit.grasps
                or len(record.stable_poses) != commit.stable_poses
            ):
                problems.append(Problem(oid, None, "grasp or pose counts differ from the commit"))
    return problems


def _check_views(
    oid: str, group: zarr.Group, commit: ObjectCommit, tolerance: float
) -> list[Problem]:
    problems: list[Problem] = []
    try:
        offsets = read(group, "labels/offsets")
        ints, floats = read(group, "labels/ints"), read(group, "labels/floats")
        intrinsics = read(group, "views/intrinsics")
        poses = read(group, "views/T_world_camera")
        pose_index, view_index = read(group, "views/pose_index"), read(group, "views/view_index")
    except Exception as err:
        return [Problem(oid, None, f"view tables cannot be read ({_brief(err)})")]
    if len(offsets) != commit.views + 1 or offsets[-1] != commit.label_rows:
        problems.append(Problem(oid, None, "label offsets disagree with the commit"))
        return problems
    depth_hash, instance_hash = hashlib.sha256(), hashlib.sha256()
    for j in range(commit.views):
        try:
            steps, instance = read(group, "views/depth", j), read(group, "views/instance", j)
        except Exception as err:
            problems.append(Problem(oid, j, f"image chunk cannot be read ({_brief(err)})"))
            continue
        depth_hash.update(np.ascontiguousarray(steps).tobytes())
        instance_hash.update(np.ascontiguousarray(instance).tobytes())
        rows = unpack_rows(ints[offsets[j] : offsets[j + 1]], floats[offsets[j] : offsets[j + 1]])
        try:
            view_record(
                oid,
                int(pose_index[j]),
                int(view_index[j]),
                steps,
                instance,
                intrinsics[j],
                poses[j],
                rows,
            )
        except ValidationError as err:
            problems.append(Problem(oid, j, _brief(err)))
            continue
        problems += _check_row_depths(oid, j, steps, rows, tolerance)
    if not any(p.view is not None for p in problems):
        for name, h in (("views/depth", depth_hash), ("views/instance", instance_hash)):
            if h.hexdigest() != commit.arrays[name].sha256:
                problems.append(Problem(oid, None, f"{name}: content differs from its commit"))
    return problems


def _check_row_depths(
    oid: str, view: int, steps: np.ndarray, rows: dict[str, np.ndarray], tolerance: float
) -> list[Problem]:
    """SPEC §7a: every row's pixel shows its contact's depth within the tolerance."""
    u, v = rows["uv"][:, 0], rows["uv"][:, 1]
    depth = steps[v, u].astype(np.float64) * DEPTH_UNIT
    off = np.abs(depth - rows["contact_depth"].astype(np.float64))
    bad = off > tolerance
    if not bad.any():
        return []
    return [
        Problem(
            oid,
            view,
            f"{int(bad.sum())} label rows sit on a pixel whose depth is up to "
            f"{off.max() * 1000:.1f} mm from their contact's (more than "
            f"{tolerance * 1000:.2f} mm)",
        )
    ]


def _compare(oid: str, view: int | None, name: str, data: np.ndarray, expected) -> list[Problem]:
    if tuple(data.shape) != tuple(expected.shape) or str(data.dtype) != expected.dtype:
        return [Problem(oid, view, f"{name}: shape or dtype differs from its commit")]
    if hashlib.sha256(np.ascontiguousarray(data).tobytes()).hexdigest() != expected.sha256:
        return [Problem(oid, view, f"{name}: content differs from its commit")]
    return []


def _brief(err: Exception) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {' '.join(text[:3])[:300]}"
