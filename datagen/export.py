"""A store in the authors' training layout: ``datagen export URL OUT --format gpnet``.

The layout is the one AuCoRoboticsMU/GP-net ``src/data.py`` reads and AuCoRoboticsMU/gpnet-data
``tools/render_dataset.py`` writes (docs/export.md cites both by line): a folder ``tensors/``
with, per view ``i`` (7 digits, from 0),

- ``depth_im_i.npz``       ``arr_0`` (H, W) float32 metres (0: no return), clean or Kinect-noised
- ``binary_i.npz``         ``arr_0`` (H, W) uint8, 255 on every object, 0 elsewhere
- ``contact_grasps_i.npz`` ``arr_0`` (R, 13) float32, one row per visible contact pixel
- ``centre_grasps_i.npz``  ``arr_0`` (C, 13) float32, one row per grasp-centre pixel
- ``labels_i.npy``         (4,) str: pose number, object number, object (or scene) id, pose
- ``camera_intrs_i.npy``   (4,) float64: fx, fy, cx, cy
- ``T_world_camera_i.npy`` (4, 4) float64 (ours: the authors store spherical camera parameters)

and ``train_indices.txt`` / ``val_indices.txt`` (view numbers, whole objects to one side), and
``export.json`` (the source, its digests, the options, the columns, what differs).

The 13 columns (:data:`COLUMNS`): centre u, v (pixel, rounded) and depth (m, camera z); the
anchoring contact's u, v (NaN in a centre row whose grasp shows no contact); width (m); the
quaternion w, x, y, z of the grasp in the camera frame, x from the visible contact to the
other; the hinge range (radians, the authors' ``rotation_range``: half the collision-free
region the approach was taken from, in whole steps; -1 without a free orientation); ε; and
collision-free (0 or 1).
"""

from __future__ import annotations

import json
import os
import shutil
from collections import OrderedDict
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

COLUMNS = (
    "centre_u",
    "centre_v",
    "centre_depth",
    "contact_u",
    "contact_v",
    "width",
    "quaternion_w",
    "quaternion_x",
    "quaternion_y",
    "quaternion_z",
    "hinge_range",
    "quality",
    "collision_free",
)
FORMAT = "gpnet"
METADATA = "export.json"
DIFFERENCES = (
    "Contact rows follow SPEC §7a, stricter than the authors' generator: a contact is visible "
    "only where the rendered depth at its pixel matches the contact's depth within the "
    "visibility tolerance in both directions (the authors keep any contact in front of the "
    "rendered surface), so rows on depth edges are absent.",
    "Column 'quality' holds ε itself; the authors' generator writes ε x collision_free there. "
    "Their data.py multiplies by collision_free again, so the training target is the same.",
    "collision_free and hinge_range are computed for every grasp (the authors mark every "
    "grasp of ε < 0.5 as colliding, without testing it). A fully free circle has "
    "hinge_range π (the authors' generator raises an error there).",
    "A contact row is kept when its other contact projects off the image; the authors drop "
    "such grasps (centre rows here follow their rule: both contacts in the image).",
)


@dataclass(frozen=True)
class ExportOptions:
    """What an export is asked for. depth: the store's clean depth, or it through the store's
    Kinect model (``storage.loaders.transforms.kinect_noise``, seeded by ``seed`` and the view);
    val_fraction: of the objects, for ``val_indices.txt``; seed: the split's and the noise's."""

    format: Literal["gpnet"] = "gpnet"
    depth: Literal["clean", "noisy"] = "clean"
    val_fraction: float = 0.1
    seed: int = 0


def run_lengths(free: np.ndarray) -> np.ndarray:
    """(n, H) int: the length of the circular run of free orientations each free orientation
    lies in (H where the whole circle is free), 0 where it is blocked. free : (n, H) bool."""
    n, h = free.shape
    tripled = np.concatenate([free, free, free], axis=1)
    index = np.arange(3 * h)
    next_blocked = np.minimum.accumulate(np.where(~tripled, index, 3 * h)[:, ::-1], axis=1)[:, ::-1]
    last_blocked = np.maximum.accumulate(np.where(~tripled, index, -1), axis=1)
    length = next_blocked[:, h : 2 * h] - last_blocked[:, h : 2 * h] - 1
    return np.where(free, np.minimum(length, h), 0)


def hinge_ranges(
    free: np.ndarray, axes: np.ndarray, approach: np.ndarray, step_deg: float
) -> np.ndarray:
    """The authors' hinge column (n,) float32 radians: for the collision-free region the
    approach lies in, ``(length // 2) x step`` (``_get_grasp_and_rotation_flexibility`` of
    gpnet-data ``tools/render_dataset.py``); -1 where no orientation is free.

    free : (n, H) bool; axes : (n, 3) the grasps' closing axes (contact 0 to 1, object frame);
    approach : (n, 3) the chosen approach (grasp z), object frame."""
    from gpnet_datagen.workers.grasps.hinge import reference_approach

    n, h = free.shape
    if n == 0:
        return np.zeros(0, np.float32)
    z0 = reference_approach(axes)
    y0 = np.cross(z0, axes)
    # workers.grasps.hinge.approach_directions: z = cos θ z0 - sin θ y0
    theta = np.arctan2(-np.sum(approach * y0, axis=1), np.sum(approach * z0, axis=1))
    t = np.mod(theta / np.radians(step_deg), h)
    lengths = run_lengths(free)
    rows = np.arange(n)
    # a region's median lies on an orientation or half-way between two of the region's
    length = np.maximum.reduce(
        [lengths[rows, np.floor(t).astype(int) % h], lengths[rows, np.ceil(t).astype(int) % h]]
    )
    out = np.where(free.any(axis=1), (length // 2) * np.radians(step_deg), -1.0)
    return out.astype(np.float32)


def rotation_z(quaternion: np.ndarray) -> np.ndarray:
    """Third column (n, 3) of the rotations of unit quaternions (n, 4) (w, x, y, z)."""
    w, x, y, z = quaternion.astype(np.float64).T
    return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=1)


class _Placed:
    """What the export needs of the objects of one scene: their grasp tables (read once and
    kept, the ``limit`` last used) and the scene records of each scene group."""

    def __init__(self, dataset: Any, limit: int = 64) -> None:
        self.dataset = dataset
        self.limit = limit
        self._grasps: OrderedDict[str, Any] = OrderedDict()
        self._scenes: OrderedDict[str, dict[str, Any]] = OrderedDict()

    def grasps(self, object_id: str) -> Any:
        from gpnet_datagen.storage.records import object_record

        if object_id not in self._grasps:
            self._grasps[object_id] = object_record(self.dataset.object_group(object_id)).grasps
            if len(self._grasps) > self.limit:
                self._grasps.popitem(last=False)
        self._grasps.move_to_end(object_id)
        return self._grasps[object_id]

    def scene(self, group_id: str, scene_id: str) -> Any:
        from gpnet_datagen.storage.records import scene_records

        if group_id not in self._scenes:
            records = scene_records(self.dataset.scene_group(group_id))
            self._scenes[group_id] = {r.scene_id: r for r in records}
            if len(self._scenes) > self.limit:
                self._scenes.popitem(last=False)
        self._scenes.move_to_end(group_id)
        return self._scenes[group_id][scene_id]


def view_rows(sample: Any, placed: list[Any]) -> tuple[np.ndarray, np.ndarray]:
    """(contact rows (R, 13), centre rows (C, 13)) float32 of one view (:data:`COLUMNS`).

    sample : a :class:`storage.reader.ViewSample`; placed : per object of the view (instance
    k = position + 1) a :class:`render.labels.PlacedGrasps` of the scene. Contact rows are the
    stored label rows, in their order. Centre rows are every grasp whose two contacts project
    into the image (the authors' rule), one per centre pixel, the highest ε x collision-free
    first, then the lowest (object, grasp); a grasp with a stored row carries that row's
    contact and orientation, another its unflipped orientation and NaN for the contact."""
    from scipy.spatial.transform import Rotation

    from gpnet_datagen.render.cameras import Camera, project
    from gpnet_datagen.render.labels import view_approaches

    labels = sample.labels
    height, width = sample.depth.shape
    camera = Camera(sample.intrinsics, sample.T_world_camera, width, height)
    T_camera_world = camera.T_camera_world

    # contact rows: the stored rows, their hinge from the approach their quaternion holds
    hinge = np.zeros(len(labels["q"]), np.float32)
    for k, p in enumerate(placed, start=1):
        mine = labels["object_index"] == k
        if not mine.any():
            continue
        ids = labels["grasp_id"][mine]
        R_object_camera = (T_camera_world @ p.T_world_object)[:3, :3].T
        approach = rotation_z(labels["quaternion"][mine]) @ R_object_camera.T
        hinge[mine] = hinge_ranges(p.free[ids], p.grasps.axes[ids], approach, p.step_deg)
    centre_uv = np.round(labels["tcp_uv"])
    contact = np.column_stack(
        [
            centre_uv,
            labels["tcp_depth"],
            labels["uv"],
            labels["width"],
            labels["quaternion"],
            hinge,
            labels["epsilon"],
            labels["collision_free"],
        ]
    ).astype(np.float32)

    # centre rows: every grasp with both contacts in the image
    parts = []
    for k, p in enumerate(placed, start=1):
        grasps = p.grasps
        T_camera_object = T_camera_world @ p.T_world_object
        R, t = T_camera_object[:3, :3], T_camera_object[:3, 3]
        contacts = grasps.contacts @ R.T + t  # (G, 2, 3)
        z = contacts[..., 2]
        pixel = np.round(project(contacts.reshape(-1, 3), sample.intrinsics)).reshape(-1, 2, 2)
        inside = (
            (z > 0)
            & (pixel[..., 0] >= 0)
            & (pixel[..., 0] < width)
            & (pixel[..., 1] >= 0)
            & (pixel[..., 1] < height)
        )
        ids = np.flatnonzero(inside.all(axis=1))
        if len(ids) == 0:
            continue
        centre = grasps.centres[ids] @ R.T + t
        uv = np.round(project(centre, sample.intrinsics))
        uv = np.clip(uv, 0, [width - 1, height - 1])
        approach = view_approaches(p, camera, ids)  # object frame
        x = grasps.axes[ids]
        frame = np.stack([x, np.cross(approach, x), approach], axis=-1)
        quaternion = Rotation.from_matrix(R @ frame, assume_valid=True).as_quat()[:, [3, 0, 1, 2]]
        quaternion *= np.where(quaternion[:, :1] < 0, -1.0, 1.0)
        collision_free = ~p.approaches.blocked[ids]
        rows = np.column_stack(
            [
                uv,
                centre[:, 2],
                np.full((len(ids), 2), np.nan),
                grasps.widths[ids],
                quaternion,
                hinge_ranges(p.free[ids], grasps.axes[ids], approach, p.step_deg),
                grasps.epsilon[ids],
                collision_free,
            ]
        )
        # a grasp with a stored row: that row (its visible contact, its flipped orientation);
        # a row whose other contact lies off the image has no centre row (the authors' rule)
        mine = np.flatnonzero(labels["object_index"] == k)
        where = np.minimum(np.searchsorted(ids, labels["grasp_id"][mine]), len(ids) - 1)
        found = ids[where] == labels["grasp_id"][mine]
        rows[where[found]] = contact[mine[found]]
        parts.append(np.column_stack([rows, np.full(len(ids), k), ids]))
    if not parts:
        return contact, np.zeros((0, 13), np.float32)
    every = np.concatenate(parts)
    key = every[:, 1].astype(np.int64) * width + every[:, 0].astype(np.int64)
    score = every[:, 11] * every[:, 12]
    order = np.lexsort((every[:, 14], every[:, 13], -score, key))
    first = np.ones(len(order), dtype=bool)
    first[1:] = key[order][1:] != key[order][:-1]
    return contact, every[order[first], :13].astype(np.float32)


def placed_grasps(sample: Any, source: _Placed, group_id: str) -> list[Any]:
    """The :class:`render.labels.PlacedGrasps` of every object of the view, in instance order."""
    from gpnet_datagen.render.labels import PlacedGrasps

    scene = source.scene(group_id, sample.scene_id)
    return [
        PlacedGrasps(
            grasps=source.grasps(oid),
            T_world_object=scene.T_world_object[k - 1],
            free=scene.free[scene.object_rows(k)],
            positive=scene.positive[scene.object_rows(k)],
            step_deg=scene.step_deg,
            index=k,
        )
        for k, oid in enumerate(sample.object_ids, start=1)
    ]


def _save_npz(path: Path, array: np.ndarray) -> None:
    with open(path, "wb") as f:
        np.savez_compressed(f, array)


def _save_npy(path: Path, array: np.ndarray) -> None:
    with open(path, "wb") as f:
        np.save(f, array)


def export_views(
    dataset: Any, tensors: Path, options: ExportOptions, progress: Callable[[int], None]
) -> Iterator[tuple[int, int, int]]:
    """Write every view of ``dataset`` into ``tensors``; yields (view, contact rows, centre
    rows) as each is written."""
    from gpnet_datagen.storage.loaders.transforms import kinect_noise

    source = _Placed(dataset)
    object_number = {c.id: n for n, c in enumerate(dataset.objects)}
    scene_number = {c.id: len(object_number) + n for n, c in enumerate(dataset.scenes)}
    poses: dict[tuple[str, int], int] = {}
    for i in range(len(dataset)):
        sample = dataset[i]
        group_id, _ = dataset.locate(i)
        contact, centre = view_rows(sample, placed_grasps(sample, source, group_id))
        depth = sample.depth
        if options.depth == "noisy":
            depth = kinect_noise(depth, np.random.default_rng([options.seed, i]))
        number = object_number.get(group_id, scene_number.get(group_id, -1))
        pose = poses.setdefault((group_id, sample.pose_index), len(poses))
        name = f"{i:07d}"
        _save_npz(tensors / f"depth_im_{name}.npz", depth.astype(np.float32))
        _save_npz(tensors / f"binary_{name}.npz", np.where(sample.mask, 255, 0).astype(np.uint8))
        _save_npz(tensors / f"contact_grasps_{name}.npz", contact)
        _save_npz(tensors / f"centre_grasps_{name}.npz", centre)
        K = sample.intrinsics
        _save_npy(
            tensors / f"camera_intrs_{name}.npy", np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
        )
        _save_npy(tensors / f"T_world_camera_{name}.npy", sample.T_world_camera)
        label = np.array([pose, number, sample.object_id or sample.scene_id, sample.pose_index])
        _save_npy(tensors / f"labels_{name}.npy", label)
        progress(1)
        yield i, len(contact), len(centre)


def export_gpnet(
    url: str,
    out: str | Path,
    options: ExportOptions,
    overwrite: bool = False,
    quiet: bool = False,
    storage_options: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Export the store at ``url`` into the folder ``out`` (written beside it, then moved into
    place: a failed export leaves ``out`` as it was); returns what ``export.json`` holds.

    ``FileExistsError`` where ``out`` holds something and ``overwrite`` is not set; the
    reader's ``FileNotFoundError`` / ``StoreError`` for a store that does not open."""
    from tqdm import tqdm

    from gpnet_datagen.storage.checks.data_digest import data_digest
    from gpnet_datagen.storage.reader import open_dataset
    from gpnet_datagen.storage.software import package_version

    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not overwrite:
        raise FileExistsError(f"{out} exists and is not empty (--overwrite replaces it)")
    dataset = open_dataset(url, **(storage_options or {}))
    staging = out.parent / f".{out.name}.export-{os.getpid()}"
    if staging.exists():
        shutil.rmtree(staging)
    tensors = staging / "tensors"
    tensors.mkdir(parents=True)
    try:
        bar = tqdm(total=len(dataset), unit="view", desc="export", disable=quiet)
        rows = centres = empty = 0
        with bar:
            for _, r, c in export_views(dataset, tensors, options, bar.update):
                rows, centres, empty = rows + r, centres + c, empty + (r == 0)
        split = dataset.split(options.seed, (1.0 - options.val_fraction, options.val_fraction, 0.0))
        np.savetxt(staging / "train_indices.txt", np.sort(split["train"]), fmt="%d")
        np.savetxt(staging / "val_indices.txt", np.sort(split["val"]), fmt="%d")
        metadata = {
            "format": FORMAT,
            "source": str(url),
            "data_sha256": data_digest(url, **(storage_options or {})),
            "config_digest": dataset.manifest.config_digest,
            "options": asdict(options),
            "package_version": package_version(),
            "views": len(dataset),
            "object_views": dataset.object_view_count,
            "train_views": int(len(split["train"])),
            "val_views": int(len(split["val"])),
            "contact_rows": rows,
            "centre_rows": centres,
            # their data.py returns two values for these, three for the others (docs/export.md)
            "views_without_contact_rows": empty,
            "columns": list(COLUMNS),
            "differences": list(DIFFERENCES),
        }
        (staging / METADATA).write_text(json.dumps(metadata, indent=1) + "\n")
        if out.exists():
            shutil.rmtree(out) if out.is_dir() else out.unlink()
        staging.rename(out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return metadata
