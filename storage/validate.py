"""Checking a store: every committed object and view against the schemas and the commits."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import google_crc32c
import numpy as np
import zarr
from pydantic import ValidationError

from gpnet_datagen.schemas.manifest import ArrayDigest, ObjectCommit, RunManifest, SceneCommit
from gpnet_datagen.schemas.scenes import SceneRecord
from gpnet_datagen.storage.encoded_views import IMAGE_ARRAYS
from gpnet_datagen.storage.layout import (
    COMMITS,
    DEPTH_UNIT,
    SCENE_COMMITS,
    commit_key,
    is_commit_key,
    object_path,
    scene_commit_key,
    scene_path,
)
from gpnet_datagen.storage.reader import read_commits, read_scene_commits, unpack_rows
from gpnet_datagen.storage.records import object_record, scene_record, view_record
from gpnet_datagen.storage.store import list_prefix, open_store, read
from gpnet_datagen.storage.writer import read_manifest, scalars_digest, scene_scalars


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
    scenes = read_scene_commits(store)
    readable = {scene_commit_key(c.scene_id) for c in scenes}
    for key in list_prefix(store, f"{SCENE_COMMITS}/"):
        if is_commit_key(key, SCENE_COMMITS) and key not in readable:
            problems.append(Problem(key.split("/")[1], None, f"{key} does not parse as a commit"))
    grasps = {c.object_id: c.grasps for c in commits if c.status == "ok"}
    for scene in scenes:
        if scene.status == "ok":
            problems += _check_scene(store, scene, grasps, tolerance)
    return problems + _software_problems(manifest, [*commits, *scenes])


def _software_problems(
    manifest: RunManifest, commits: list[ObjectCommit | SceneCommit]
) -> list[Problem]:
    """One problem per group of commits written under other software than the manifest
    records (a resume forced past its check, a cluster node with other versions installed)."""
    if manifest.software is None:
        return []  # a store made before software was recorded: nothing to compare with
    expected = manifest.software.digest()
    others: dict[str, list[str]] = {}
    for commit in commits:
        if commit.software_sha256 != expected:
            name = commit.object_id if isinstance(commit, ObjectCommit) else commit.scene_id
            others.setdefault(commit.software_sha256, []).append(name)
    return [
        Problem(
            "<store>",
            None,
            f"{len(names)} commit(s) ({', '.join(names[:3])}{', ...' if len(names) > 3 else ''})"
            + (
                " record no software"
                if not digest
                else f" were written under software {digest[:12]}, not the manifest's "
                f"{expected[:12]}"
            )
            + ": the store mixes the output of two software versions",
        )
        for digest, names in sorted(others.items())
    ]


def _check_scene(
    store: Any, commit: SceneCommit, grasps: dict[str, int], tolerance: float
) -> list[Problem]:
    """A scene's record against its commit and its objects, and its views (instances, and
    rows against instances, depth and the scene's grasp flags)."""
    sid = commit.scene_id
    try:
        group = zarr.open_group(store, path=scene_path(sid), mode="r")
        scene = scene_record(group)
    except (FileNotFoundError, KeyError, ValueError) as err:  # ValidationError included
        return [Problem(sid, None, f"scene record: {_brief(err)}")]
    problems = []
    if scalars_digest(scene_scalars(scene)) != commit.record_sha256:
        problems.append(Problem(sid, None, "scene attributes differ from their commit"))
    if scene.object_ids != commit.object_ids:
        problems.append(Problem(sid, None, "scene objects differ from its commit"))
    for k, oid in enumerate(scene.object_ids, start=1):
        rows = scene.object_rows(k)
        if oid not in grasps:
            problems.append(Problem(sid, None, f"object {oid} is not a committed object"))
        elif rows.stop - rows.start != grasps[oid]:
            problems.append(Problem(sid, None, f"object {oid}: grasp flags for another count"))
    problems += _check_arrays(sid, group, commit)
    if problems:
        return problems
    return _check_views(sid, group, commit, tolerance, _scene_rows(sid, scene))


def _scene_rows(sid: str, scene: SceneRecord):
    """The per-view check of a scene's instance map and rows against its grasp flags."""
    count = len(scene.object_ids)
    start = scene.grasp_offsets[:-1]
    sizes = np.diff(scene.grasp_offsets)

    def check(j: int, instance: np.ndarray, rows: dict[str, np.ndarray]) -> list[Problem]:
        if instance.max(initial=0) > count:
            return [Problem(sid, j, f"instance map names an object past the scene's {count}")]
        k, g = rows["object_index"].astype(np.int64), rows["grasp_id"].astype(np.int64)
        if np.any((k < 1) | (k > count) | (g < 0)) or np.any(g >= sizes[np.clip(k, 1, count) - 1]):
            return [Problem(sid, j, "a row names an object or grasp the scene does not hold")]
        flat = start[k - 1] + g
        if not np.array_equal(rows["q"].astype(bool), scene.positive[flat]):
            return [Problem(sid, j, "row q disagrees with the scene's grasp flags")]
        if not np.array_equal(rows["collision_free"], scene.free[flat].any(axis=1)):
            return [Problem(sid, j, "row collision_free disagrees with the scene's flags")]
        return []

    return check


def _object_rows(oid: str, group: Any) -> Any:
    """The per-view check of an object's rows against its own tables: each row names a grasp
    of its table, with that grasp's ε and width, and the q and collision-free flags of the
    view's stable pose; None where a table cannot be read (its own check reports it)."""
    try:
        pose_index = read(group, "views/pose_index")
        positive, free = read(group, "hinge/positive"), read(group, "hinge/collision_free")
        epsilon, widths = read(group, "grasps/epsilon"), read(group, "grasps/widths")
    except Exception:  # zarr raises codec-specific errors for corrupt chunks
        return None

    def check(j: int, instance: np.ndarray, rows: dict[str, np.ndarray]) -> list[Problem]:
        g, p = rows["grasp_id"].astype(np.int64), int(pose_index[j])
        if not 0 <= p < len(positive):
            return [Problem(oid, j, f"view of stable pose {p}, which the object does not hold")]
        if np.any((g < 0) | (g >= len(epsilon))):
            return [Problem(oid, j, "a row names a grasp the object does not hold")]
        if not np.array_equal(rows["q"].astype(bool), positive[p, g]):
            return [Problem(oid, j, "row q disagrees with the object's hinge flags")]
        if not np.array_equal(rows["collision_free"], free[p, g]):
            return [Problem(oid, j, "row collision_free disagrees with the object's hinge")]
        same = (rows["epsilon"] == epsilon[g].astype(np.float32)) & (
            rows["width"] == widths[g].astype(np.float32)
        )
        if not same.all():
            return [Problem(oid, j, "row epsilon or width differs from its grasp's")]
        return []

    return check


def _check_arrays(gid: str, group: Any, commit: ObjectCommit | SceneCommit) -> list[Problem]:
    """Every array of a group but the images (read view by view) against its commit."""
    problems = []
    for name, expected in commit.arrays.items():
        if name in IMAGE_ARRAYS:
            continue
        try:
            data = read(group, name)
        except Exception as err:  # zarr raises codec-specific errors for corrupt chunks
            problems.append(Problem(gid, None, f"{name}: cannot be read ({_brief(err)})"))
            continue
        problems += _compare(gid, None, name, data, expected)
    return problems


def _check_object(store: Any, commit: ObjectCommit, tolerance: float) -> list[Problem]:
    oid = commit.object_id
    try:
        group = zarr.open_group(store, path=object_path(oid), mode="r")
    except (FileNotFoundError, KeyError, ValueError) as err:
        return [Problem(oid, None, f"committed but its group cannot be opened: {err}")]
    problems = _check_views(oid, group, commit, tolerance, _object_rows(oid, group))
    problems += _check_arrays(oid, group, commit)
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
            if record.settle is not None and (
                record.dropped_poses != commit.dropped_poses
                or record.extent != commit.extent
                or record.size_cap != commit.size_cap
            ):
                problems.append(Problem(oid, None, "dropped poses or size differ from the commit"))
    return problems


def _check_views(
    oid: str,
    group: zarr.Group,
    commit: ObjectCommit | SceneCommit,
    tolerance: float,
    check_rows: Any = None,
) -> list[Problem]:
    """Every view of an object's or a scene's group: schema, §7a depths, the image digests;
    ``check_rows(j, instance, rows)`` adds a scene's own checks."""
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
    depth_hash, instance_hash = (_ImageDigest(commit.arrays.get(n)) for n in IMAGE_ARRAYS)
    for j in range(commit.views):
        try:
            steps, instance = read(group, "views/depth", j), read(group, "views/instance", j)
        except Exception as err:
            problems.append(Problem(oid, j, f"image chunk cannot be read ({_brief(err)})"))
            continue
        depth_hash.update(steps)
        instance_hash.update(instance)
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
        if check_rows is not None:
            problems += check_rows(j, instance, rows)
    if not any(p.view is not None for p in problems):
        for name, h in (("views/depth", depth_hash), ("views/instance", instance_hash)):
            if not h.matches():
                problems.append(Problem(oid, None, f"{name}: content differs from its commit"))
    return problems


class _ImageDigest:
    """The digest a commit gives of an image array, computed view by view: CRC32C (what
    this version writes) or SHA-256 (earlier stores)."""

    def __init__(self, expected: ArrayDigest | None) -> None:
        self.expected = expected
        self._sha = hashlib.sha256() if expected is not None and expected.sha256 else None
        self._crc = 0

    def update(self, image: np.ndarray) -> None:
        data = np.ascontiguousarray(image).tobytes()
        if self._sha is not None:
            self._sha.update(data)
        else:
            self._crc = google_crc32c.extend(self._crc, data)

    def matches(self) -> bool:
        if self.expected is None:
            return False
        if self._sha is not None:
            return self._sha.hexdigest() == self.expected.sha256
        return f"{self._crc:08x}" == self.expected.crc32c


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
