"""Checking a store: every committed task's annotation, scenes and views against the schemas
and the commits."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import google_crc32c
import numpy as np
import zarr
from pydantic import ValidationError

from gpnet_datagen.schemas.manifest import SCHEMA_VERSION, Commit, RunManifest
from gpnet_datagen.schemas.scenes import SceneRecord
from gpnet_datagen.storage.checks.sink import placed_depths, support_boxes
from gpnet_datagen.storage.encoded_views import IMAGE_ARRAYS, ROW_TABLES
from gpnet_datagen.storage.layout import (
    COMMITS,
    DEPTH_CHANNEL,
    DEPTH_UNIT,
    IMAGE_CHANNELS,
    IMAGES,
    IMAGES_SHARD,
    INSTANCE_CHANNEL,
    LABEL_FLOATS,
    LABEL_INTS,
    PACKED,
    commit_key,
    is_commit_key,
    object_path,
    scene_path,
)
from gpnet_datagen.storage.packed import packed_arrays
from gpnet_datagen.storage.reader import read_commits, unpack_rows
from gpnet_datagen.storage.records import object_record, scene_records, view_record
from gpnet_datagen.storage.store import get_bytes, list_prefix, open_store, read
from gpnet_datagen.storage.writer import read_manifest, scalars_digest, scene_scalars


@dataclass(frozen=True)
class Problem:
    """One bad record: the task (an object's id or a clutter scene's), the view of its scene
    group (``None`` for the task's records) and what."""

    group_id: str
    view: int | None
    message: str

    def __str__(self) -> str:
        where = self.group_id if self.view is None else f"{self.group_id} view {self.view}"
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
    if manifest.schema_version != SCHEMA_VERSION:
        message = (
            f"store schema {manifest.schema_version}, not the {SCHEMA_VERSION} this version "
            "reads: regenerate it, or validate it with the version that made it"
        )
        return [Problem("<store>", None, message)]
    problems: list[Problem] = []
    commits = read_commits(store)
    readable = {commit_key(c.id) for c in commits}
    for key in list_prefix(store, f"{COMMITS}/"):
        if is_commit_key(key) and key not in readable:
            # commits are written in one operation: this one is damaged
            problems.append(Problem(key.split("/")[1], None, f"{key} does not parse as a commit"))
    # SPEC §7a with the stored depth's rounding (half a step) and float32 depths
    tolerance = manifest.config.render.visibility_tolerance + DEPTH_UNIT / 2 + 1e-5
    root = zarr.open_group(store, mode="r")
    grasps = _GraspTables(root, {c.id for c in commits if c.kind == "object" and c.status == "ok"})
    for commit in commits:
        if commit.status == "ok":
            problems += _check_task(
                root, commit, grasps, tolerance, manifest.config.render.table_size
            )
    return problems + _software_problems(manifest, commits)


def _software_problems(manifest: RunManifest, commits: list[Commit]) -> list[Problem]:
    """One problem per group of commits written under other software than the manifest
    records (a resume forced past its check, a cluster node with other versions installed)."""
    if manifest.software is None:
        return []  # a store made before software was recorded: nothing to compare with
    expected = manifest.software.digest()
    others: dict[str, list[str]] = {}
    for commit in commits:
        if commit.software_sha256 != expected:
            others.setdefault(commit.software_sha256, []).append(commit.id)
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


class _GraspTables:
    """The ε and widths (G,) of each committed object's grasps and its mesh's vertices
    (V, 3), read once, for every scene that places it."""

    def __init__(self, root: zarr.Group, committed: set[str]) -> None:
        self.root, self.committed = root, committed
        self._kept: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray] | None] = {}

    def of(self, oid: str) -> tuple[np.ndarray, np.ndarray] | None:
        """(epsilon, widths) of object ``oid``; None where it is not committed or unreadable
        (its own check reports why)."""
        tables = self._tables(oid)
        return None if tables is None else tables[:2]

    def vertices(self, oid: str) -> np.ndarray | None:
        """(V, 3) object frame vertices of ``oid``'s mesh; None as for :meth:`of`."""
        tables = self._tables(oid)
        return None if tables is None else tables[2]

    def _tables(self, oid: str) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        if oid not in self._kept:
            try:
                path = object_path(oid)
                self._kept[oid] = (
                    read(self.root, f"{path}/grasps/epsilon"),
                    read(self.root, f"{path}/grasps/widths"),
                    read(self.root, f"{path}/mesh/vertices"),
                )
            except Exception:  # zarr raises codec-specific errors for corrupt chunks
                self._kept[oid] = None
        return self._kept[oid] if oid in self.committed else None


def _check_task(
    root: zarr.Group,
    commit: Commit,
    grasps: _GraspTables,
    tolerance: float,
    table_size: tuple[float, float],
) -> list[Problem]:
    """A task's arrays against its commit; an object's annotation; its scenes against their
    objects (an object's scenes against its stable poses and hinge); then its views."""
    gid = commit.id
    problems = _check_arrays(gid, root, commit)
    annotation = None
    if commit.kind == "object":
        found, annotation = _check_annotation(root, commit)
        problems += found
    try:
        group = zarr.open_group(root.store, path=scene_path(gid), mode="r")
        scenes = scene_records(group)
    except Exception as err:  # missing, a ValidationError, a codec's error on a damaged chunk
        return problems + [Problem(gid, None, f"scene group: {_brief(err)}")]
    scalars = [scene_scalars(s) for s in scenes]
    if scalars_digest(scalars) != commit.scenes_sha256 or len(scenes) != commit.scenes:
        problems.append(Problem(gid, None, "scene attributes differ from their commit"))
    if commit.kind == "scene" and any(
        (s.object_ids, s.mode, s.support) != (commit.object_ids, commit.mode, commit.support)
        for s in scenes
    ):  # the commit's ids decide the splits: they must be the scene's
        problems.append(Problem(gid, None, "scene objects, mode or support differ from its commit"))
    placed = [p for scene in scenes for p in _check_placed(gid, scene, grasps, table_size)]
    if annotation is not None:
        placed += _check_pose_scenes(gid, scenes, annotation)
    if placed:  # rows cannot be read against scenes that do not hold
        return problems + placed
    check_rows = _scene_rows(gid, group, scenes, grasps)
    return _check_views(gid, group, commit, tolerance, check_rows) + problems


def _check_annotation(root: zarr.Group, commit: Commit) -> tuple[list[Problem], Any]:
    """An object's annotation against its commit; the record, where it reads."""
    oid = commit.id
    try:
        group = zarr.open_group(root.store, path=object_path(oid), mode="r")
    except (FileNotFoundError, KeyError, ValueError) as err:
        return [Problem(oid, None, f"committed but its group cannot be opened: {err}")], None
    stored: Any = group.attrs.get("record", {})
    if scalars_digest(dict(stored)) != commit.record_sha256:
        return [Problem(oid, None, "record attributes differ from their commit")], None
    try:
        record = object_record(group)
    except Exception as err:  # ValidationError, and zarr's codec errors for corrupt chunks
        return [Problem(oid, None, f"object record: {_brief(err)}")], None
    problems = []
    if len(record.grasps) != commit.grasps or len(record.stable_poses) != commit.stable_poses:
        problems.append(Problem(oid, None, "grasp or pose counts differ from the commit"))
    if record.settle is not None and (
        record.dropped_poses != commit.dropped_poses
        or record.extent != commit.extent
        or record.size_cap != commit.size_cap
    ):
        problems.append(Problem(oid, None, "dropped poses or size differ from the commit"))
    return problems, record


SUNK_TOLERANCE = 1e-3  # m a placed mesh may reach into its support (contact slop)


def _check_placed(
    gid: str, scene: SceneRecord, grasps: _GraspTables, table_size: tuple[float, float]
) -> list[Problem]:
    """Every object a scene places is committed, with as many grasps as the scene flags,
    and no placed mesh's triangles reach more than ``SUNK_TOLERANCE`` into the support (its
    boxes, or the open table's slab of ``table_size``: a body smaller than its object lets it
    sink, SPEC §11) or into another placed mesh (SPEC §9, §11a). A lone object in its stable
    pose is placed by construction."""
    problems = []
    boxes = support_boxes(scene, table_size)
    meshes: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]] = []
    for k, oid in enumerate(scene.object_ids, start=1):
        rows = scene.object_rows(k)
        table = grasps.of(oid)
        if table is None:
            problems.append(Problem(gid, None, f"object {oid} is not a committed object"))
            continue
        if rows.stop - rows.start != len(table[0]):
            problems.append(Problem(gid, None, f"object {oid}: grasp flags for another count"))
        vertices = grasps.vertices(oid)
        if scene.mode == "single" or vertices is None or not len(vertices):
            continue
        try:
            faces = read(grasps.root, f"{object_path(oid)}/mesh/faces")
        except Exception:  # its own check reports a damaged mesh
            continue
        meshes.append((oid, vertices, faces, scene.T_world_object[k - 1]))
    if not meshes:
        return problems
    into_support, into_others = placed_depths(
        [(v, f) for _, v, f, _ in meshes], np.array([T for *_, T in meshes]), boxes
    )
    for (oid, *_), depth in zip(meshes, into_support, strict=True):
        if depth > SUNK_TOLERANCE:
            problems.append(
                Problem(
                    gid,
                    None,
                    f"object {oid} reaches {depth * 1000:.1f} mm into the support (more than "
                    f"{SUNK_TOLERANCE * 1000:g} mm)",
                )
            )
    for a, b in zip(*np.nonzero(np.triu(into_others > SUNK_TOLERANCE, 1)), strict=True):
        problems.append(
            Problem(
                gid,
                None,
                f"objects {meshes[a][0]} and {meshes[b][0]} reach {into_others[a, b] * 1000:.1f} "
                f"mm into each other (more than {SUNK_TOLERANCE * 1000:g} mm)",
            )
        )
    return problems


def _check_pose_scenes(gid: str, scenes: list[SceneRecord], record: Any) -> list[Problem]:
    """An object's scene s is it alone in stable pose s, its flags the hinge's there."""
    hinge, poses = record.hinge, record.stable_poses.transforms
    if len(scenes) != len(poses):
        return [Problem(gid, None, "not one scene per stable pose")]
    for s, scene in enumerate(scenes):
        same = (
            scene.mode == "single"
            and scene.object_ids == (gid,)
            and np.array_equal(scene.T_world_object[0], poses[s])
            and np.array_equal(scene.free, hinge.free[s])
            and np.array_equal(scene.positive, hinge.positive[s])
        )
        if not same:
            return [Problem(gid, None, f"scene {s} is not the object in its stable pose {s}")]
    return []


def _scene_rows(gid: str, group: Any, scenes: list[SceneRecord], grasps: _GraspTables):
    """The per-view check of a view's instance map and rows against its scene: each row
    names a grasp its scene holds, with the scene's q and collision-free flags and that
    grasp's ε and width; None where a table cannot be read (its own check reports it)."""
    try:
        scene_index = read(group, "views/scene_index")
        pose_index = read(group, "views/pose_index")
    except Exception:  # zarr raises codec-specific errors for corrupt chunks
        return None
    tables = [[grasps.of(oid) for oid in scene.object_ids] for scene in scenes]

    def check(j: int, instance: np.ndarray, rows: dict[str, np.ndarray]) -> list[Problem]:
        s = int(scene_index[j])
        if not 0 <= s < len(scenes):
            return [Problem(gid, j, f"view of scene {s}, which the group does not hold")]
        # an object's scene s is its stable pose s; a clutter scene's views have pose 0
        if int(pose_index[j]) != (s if scenes[s].mode == "single" else 0):
            return [Problem(gid, j, f"pose {int(pose_index[j])} is not that of its scene {s}")]
        scene, count = scenes[s], len(scenes[s].object_ids)
        if instance.max(initial=0) > count:
            return [Problem(gid, j, f"instance map names an object past the scene's {count}")]
        k, g = rows["object_index"].astype(np.int64), rows["grasp_id"].astype(np.int64)
        sizes = np.diff(scene.grasp_offsets)
        if np.any((k < 1) | (k > count) | (g < 0)) or np.any(g >= sizes[np.clip(k, 1, count) - 1]):
            return [Problem(gid, j, "a row names an object or grasp the scene does not hold")]
        flat = scene.grasp_offsets[:-1][k - 1] + g
        if not np.array_equal(rows["q"].astype(bool), scene.positive[flat]):
            return [Problem(gid, j, "row q disagrees with the scene's grasp flags")]
        if not np.array_equal(rows["collision_free"], scene.free[flat].any(axis=1)):
            return [Problem(gid, j, "row collision_free disagrees with the scene's flags")]
        for index, table in enumerate(tables[s], start=1):
            mine = k == index
            if table is not None and mine.any():
                epsilon, widths = table
                same = (rows["epsilon"][mine] == epsilon[g[mine]].astype(np.float32)) & (
                    rows["width"][mine] == widths[g[mine]].astype(np.float32)
                )
                if not same.all():
                    return [Problem(gid, j, "row epsilon or width differs from its grasp's")]
        return []

    return check


def _check_arrays(gid: str, root: zarr.Group, commit: Commit) -> list[Problem]:
    """Every array of a task but the images (read view by view) against its commit."""
    problems: list[Problem] = []
    packs: dict[str, dict[str, np.ndarray] | Exception] = {}  # each group's, read once
    for name, expected in commit.arrays.items():
        if any(name.endswith(f"/{image}") for image in IMAGE_ARRAYS):
            continue
        try:
            data = _stored(root, name, packs)
        except _PackUnreadable as err:  # one problem for the pack, not one per member
            message = f"{err.path}: cannot be read ({_brief(err.cause)})"
            if all(p.message != message for p in problems):
                problems.append(Problem(gid, None, message))
            continue
        except Exception as err:  # zarr raises codec-specific errors for corrupt chunks
            problems.append(Problem(gid, None, f"{name}: cannot be read ({_brief(err)})"))
            continue
        problems += _compare(gid, None, name, data, expected)
    return problems


class _PackUnreadable(Exception):
    """A group's packed arrays cannot be read: ``path`` (the pack), ``cause`` (why)."""

    def __init__(self, path: str, cause: Exception) -> None:
        super().__init__(path)
        self.path, self.cause = path, cause


def _stored(
    root: zarr.Group, name: str, packs: dict[str, dict[str, np.ndarray] | Exception]
) -> np.ndarray:
    """The array at store path ``name`` (``<kind>/<id>/<member>``): a member of its group's
    packed arrays (``packs`` keeps each group's, or the error reading it gave), or an array
    of its own (a scene group's label rows)."""
    parts = name.split("/", 2)
    if len(parts) < 3 or parts[2] in ROW_TABLES:
        return read(root, name)
    group = "/".join(parts[:2])
    if group not in packs:
        try:
            packs[group] = packed_arrays(zarr.open_group(root.store, path=group, mode="r"))
        except Exception as err:  # a corrupt chunk, a missing group
            packs[group] = err
    found = packs[group]
    if isinstance(found, Exception):
        raise _PackUnreadable(f"{group}/{PACKED}", found)
    if parts[2] not in found:
        raise KeyError(f"{group} packs no array {parts[2]}")
    return found[parts[2]]


def _check_views(
    gid: str,
    group: zarr.Group,
    commit: Commit,
    tolerance: float,
    check_rows: Any = None,
) -> list[Problem]:
    """Every view of a scene group: schema, §7a depths, the image digests;
    ``check_rows(j, instance, rows)`` adds the checks against the view's scene."""
    problems: list[Problem] = []
    try:
        tables = packed_arrays(group)
        offsets = tables["labels/offsets"]
        ints, floats = read(group, LABEL_INTS), read(group, LABEL_FLOATS)
        intrinsics = tables["views/intrinsics"]
        poses = tables["views/T_world_camera"]
        pose_index, view_index = tables["views/pose_index"], tables["views/view_index"]
    except Exception as err:
        return [Problem(gid, None, f"view tables cannot be read ({_brief(err)})")]
    if len(offsets) != commit.views + 1 or offsets[-1] != commit.label_rows:
        problems.append(Problem(gid, None, "label offsets disagree with the commit"))
        return problems
    images_path = f"{scene_path(gid)}/{IMAGES}"
    for j in range(commit.views):
        try:
            images = read(group, IMAGES, j)  # (2, H, W): the depth steps, the instance map
            steps, instance = images[DEPTH_CHANNEL], images[INSTANCE_CHANNEL]
        except Exception as err:
            message = f"{images_path}: the view's chunk cannot be read ({_brief(err)})"
            problems.append(Problem(gid, j, message))
            continue
        rows = unpack_rows(ints[offsets[j] : offsets[j + 1]], floats[offsets[j] : offsets[j + 1]])
        try:
            view_record(
                gid,
                int(pose_index[j]),
                int(view_index[j]),
                steps,
                instance,
                intrinsics[j],
                poses[j],
                rows,
            )
        except ValidationError as err:
            problems.append(Problem(gid, j, _brief(err)))
            continue
        problems += _check_row_depths(gid, j, steps, rows, tolerance)
        if check_rows is not None:
            problems += check_rows(j, instance, rows)
    if not any(p.view is not None for p in problems):
        expected = commit.arrays.get(images_path)
        chunks = commit.views * IMAGE_CHANNELS
        stored = _stored_chunks_crc32c(group.store, images_path, chunks)
        if expected is None or stored != expected.stored_crc32c:
            problems.append(Problem(gid, None, f"{images_path}: content differs from its commit"))
    return problems


def _stored_chunks_crc32c(store: Any, path: str, chunks: int) -> str | None:
    """The CRC32C (8 hex digits) of the stored chunks of the image array at ``path``, in
    their order (view by view, channel by channel), each chunk's blosc bytes without the
    CRC32C that ends it (over a chunk and its own CRC32C, a CRC32C is the same for any
    content), as the writer computes it (``schemas.manifest.ArrayDigest``); None where its
    one shard is missing or its index of ``chunks`` (offset, size) pairs does not lie in it."""
    if not chunks:
        return f"{0:08x}"
    data = get_bytes(store, f"{path}/{IMAGES_SHARD}")
    if data is None or len(data) < 16 * chunks + 4:
        return None
    index = np.frombuffer(data, "<u8", 2 * chunks, len(data) - 16 * chunks - 4).reshape(-1, 2)
    crc, whole = 0, memoryview(data)
    for offset, size in index.tolist():
        if size < 4 or offset + size > len(data):
            return None
        crc = google_crc32c.extend(crc, whole[offset : offset + size - 4])
    return f"{crc:08x}"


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
