"""Reading a store: committed objects only, random access to views, splits by object."""

from __future__ import annotations

import asyncio
import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.abc.store import Store
from zarr.core.sync import sync

from gpnet_datagen.schemas.manifest import SCHEMA_VERSION, Commit, RunManifest
from gpnet_datagen.storage.allocator import keep_freed_memory
from gpnet_datagen.storage.chunks import ChunkReader, rows, rows_now
from gpnet_datagen.storage.layout import (
    COMMIT_ATTRIBUTE,
    COMMITS,
    DEPTH_CHANNEL,
    DEPTH_UNIT,
    FLOAT_COLUMNS,
    IMAGES,
    INSTANCE_CHANNEL,
    INT_COLUMNS,
    LABEL_FLOATS,
    LABEL_INTS,
    ROW_CHUNK,
    group_attributes,
    is_commit_key,
    object_path,
    scene_path,
)
from gpnet_datagen.storage.packed import packed_arrays
from gpnet_datagen.storage.store import array, get_many, list_prefix, open_store
from gpnet_datagen.storage.writer import StoreError, read_manifest


@dataclass(frozen=True)
class ViewSample:
    """One view as training code sees it.

    depth : (H, W) float32 metres (0 = no return); mask : (H, W) bool object pixels;
    instance : (H, W) uint16, 0 off every object, k on the view's k-th object
    (``object_ids[k - 1]``); intrinsics : (3, 3) float64; T_world_camera : (4, 4) float64;
    labels : row arrays by name: uv (R, 2) int32, grasp_id (R,) int32 (a row of the grasp
    table of object ``object_ids[object_index - 1]``), object_index (R,) int32, q (R,) uint8,
    collision_free (R,) bool, epsilon, width, contact_depth, tcp_depth (R,) float32,
    quaternion (R, 4) float32 (w, x, y, z), tcp_uv (R, 2) float32

    Every view belongs to one scene, ``scene_id``: a lone object in one stable pose on the open
    table is the smallest (``object_ids == (object_id,)``, instance 1 on its pixels, its id
    ``<object_id>.pose-<pose_index>``); a clutter scene's views have ``object_id`` None and
    ``pose_index`` 0. ``object_id`` always names an object, never a scene.
    """

    object_id: str | None
    pose_index: int
    view_index: int
    depth: np.ndarray
    mask: np.ndarray
    intrinsics: np.ndarray
    T_world_camera: np.ndarray
    labels: dict[str, np.ndarray]
    instance: np.ndarray
    object_ids: tuple[str, ...]
    scene_id: str


def read_commits(store: Store) -> list[Commit]:
    """Every readable commit, objects' (by id) before clutter scenes' (by id); a
    half-written one counts as none."""
    keys = [key for key in list_prefix(store, f"{COMMITS}/") if is_commit_key(key)]
    commits = [c for c in map(parse_commit, get_many(store, keys)) if c is not None]
    return sorted(commits, key=lambda c: (c.kind != "object", c.id))


def parse_commit(raw: bytes | None) -> Commit | None:
    """The commit held by a commit group's ``zarr.json``, or ``None`` where it holds none."""
    try:
        return Commit.model_validate(group_attributes(raw or b"")[COMMIT_ATTRIBUTE])
    except (ValueError, KeyError):  # pydantic's ValidationError and JSON errors included
        return None


def unpack_rows(ints: np.ndarray, floats: np.ndarray) -> dict[str, np.ndarray]:
    """Row arrays by name from the packed (R, 4) int32 and (R, 12) float32 columns."""
    f = {name: floats[:, i] for i, name in enumerate(FLOAT_COLUMNS)}
    i = {name: ints[:, k] for k, name in enumerate(INT_COLUMNS)}
    return {
        "uv": np.ascontiguousarray(ints[:, :2]),
        "grasp_id": np.ascontiguousarray(i["grasp_id"]),
        "object_index": np.ascontiguousarray(i["object_index"]),
        "q": f["q"].astype(np.uint8),
        "epsilon": np.ascontiguousarray(f["epsilon"]),
        "collision_free": f["collision_free"] > 0.5,
        "quaternion": np.ascontiguousarray(floats[:, 3:7]),
        "width": np.ascontiguousarray(f["width"]),
        "contact_depth": np.ascontiguousarray(f["contact_depth"]),
        "tcp_uv": np.ascontiguousarray(floats[:, 9:11]),
        "tcp_depth": np.ascontiguousarray(f["tcp_depth"]),
    }


class _Views:
    """Open arrays and the small per-view tables of one scene group, with the ids of its
    scenes and of the objects each places."""

    def __init__(self, store: Store, path: str) -> None:
        group = zarr.open_group(store, path=path, mode="r")
        self.group = group
        scenes: list[dict[str, Any]] = list(group.attrs["scenes"])  # type: ignore[arg-type]
        self.scene_ids = [str(s["scene_id"]) for s in scenes]
        self.object_ids = [tuple(s["object_ids"]) for s in scenes]
        self.single = [s["mode"] == "single" for s in scenes]
        tables = packed_arrays(group)  # one read: every small table of the group
        self.scene_index = tables["views/scene_index"]
        self._images = ChunkReader(store, array(group, IMAGES))  # a view: (1, 2, H, W), 2 chunks
        self._ints = ChunkReader(store, array(group, LABEL_INTS))
        self._floats = ChunkReader(store, array(group, LABEL_FLOATS))
        self.offsets = tables["labels/offsets"]
        self.intrinsics = tables["views/intrinsics"]
        self.T_world_camera = tables["views/T_world_camera"]
        self.pose_index = tables["views/pose_index"]
        self.view_index = tables["views/view_index"]

    def read(self, j: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Depth steps, instance map and packed rows of view ``j``: read directly from local
        files, else fetched concurrently through the store. The two images are two chunks of
        one array, end to end in its shard (one range read): its channels 0 and 1."""
        a, b = int(self.offsets[j]), int(self.offsets[j + 1])
        readers = (self._images, self._ints, self._floats)
        if all(r.local for r in readers):
            ints, floats = rows_now((self._ints, self._floats), a, b, ROW_CHUNK)
            images = self._images.chunk_now(j)[0]
            return images[DEPTH_CHANNEL], images[INSTANCE_CHANNEL], ints, floats

        async def fetch() -> tuple[Any, ...]:
            images, labels = await asyncio.gather(
                self._images.chunk(j), rows((self._ints, self._floats), a, b, ROW_CHUNK)
            )
            return images[0, DEPTH_CHANNEL], images[0, INSTANCE_CHANNEL], labels[0], labels[1]

        return sync(fetch())


class Dataset:
    """The committed views of a store, in a fixed order: every object's scenes (object id,
    then stable pose, then view), then every clutter scene's (scene id, then view). Every
    view belongs to one scene, a lone object's the smallest, and carries the same fields.

    ``len(ds)`` views; ``ds[i]`` a :class:`ViewSample`; ``ds.dense_targets(i)`` the training
    maps of SPEC §8; ``ds.split(seed)`` view indices split by object.
    """

    def __init__(
        self,
        store: Store,
        manifest: RunManifest,
        commits: list[Commit],
        cached_groups: int = 1024,
    ):
        self.store = store
        self.manifest = manifest
        self.commits = [c for c in commits if c.kind == "object"]
        self.objects = [c for c in self.commits if c.status == "ok"]
        self.failures = [c for c in self.commits if c.status == "failed"]
        self.scene_commits = [c for c in commits if c.kind == "scene"]
        self.scenes = [c for c in self.scene_commits if c.status == "ok"]
        # every scene group in order: (path, task id)
        self._groups = [(scene_path(c.id), c.id) for c in self.objects + self.scenes]
        counts = [c.views for c in self.objects] + [c.views for c in self.scenes]
        self._starts = np.concatenate([[0], np.cumsum(np.array(counts, dtype=np.int64))])
        self.cached_groups = cached_groups
        self._handle = lru_cache(maxsize=cached_groups)(self._open_group)

    def __getstate__(self) -> dict[str, Any]:
        """Pickled without its open groups (a spawned DataLoader worker reopens them)."""
        state = self.__dict__.copy()
        del state["_handle"]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._handle = lru_cache(maxsize=self.cached_groups)(self._open_group)

    def __len__(self) -> int:
        return int(self._starts[-1])

    @property
    def object_view_count(self) -> int:
        """Views of single objects; scene views follow them."""
        return int(self._starts[len(self.objects)])

    def _group_of(self, index: int) -> tuple[int, int]:
        if not -len(self) <= index < len(self):
            raise IndexError(f"view {index} out of range for {len(self)} views")
        index %= len(self)
        k = int(np.searchsorted(self._starts, index, side="right")) - 1
        return k, index - int(self._starts[k])

    def locate(self, index: int) -> tuple[str, int]:
        """(object or scene id, view number within it) of global view ``index``."""
        k, j = self._group_of(index)
        return self._groups[k][1], j

    def __getitem__(self, index: int) -> ViewSample:
        k, j = self._group_of(index)
        handle = self._handle(self._groups[k][0])
        steps, instance, intrinsics, T_world_camera, labels = self._stored(handle, j)
        s = int(handle.scene_index[j])
        object_ids = handle.object_ids[s]
        return ViewSample(
            object_id=object_ids[0] if handle.single[s] else None,
            pose_index=int(handle.pose_index[j]),
            view_index=int(handle.view_index[j]),
            depth=np.multiply(steps, np.float32(DEPTH_UNIT), dtype=np.float32),
            mask=instance > 0,
            intrinsics=intrinsics,
            T_world_camera=T_world_camera,
            labels=labels,
            instance=instance,
            object_ids=object_ids,
            scene_id=handle.scene_ids[s],
        )

    def stored_view(
        self, index: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """View ``index`` as the store holds it, before :class:`ViewSample`'s conversions:
        depth steps (H, W) uint16 (metres = steps x ``DEPTH_UNIT``, 0 = no return), instance
        (H, W) uint16 (its mask is ``instance > 0``), intrinsics (3, 3), T_world_camera (4, 4)
        and the label rows by name."""
        k, j = self._group_of(index)
        return self._stored(self._handle(self._groups[k][0]), j)

    @staticmethod
    def _stored(
        handle: _Views, j: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        steps, instance, ints, floats = handle.read(j)
        labels = unpack_rows(ints, floats)
        # copies: the group's tables are kept for its next views, and a caller (a transform
        # that scales the intrinsics in place) may write to what it is given
        return steps, instance, handle.intrinsics[j].copy(), handle.T_world_camera[j].copy(), labels

    def dense_targets(self, index: int) -> dict[str, np.ndarray]:
        """SPEC §8 training maps of view ``index`` (see
        :func:`storage.loaders.targets.dense_targets`)."""
        from gpnet_datagen.storage.loaders.targets import dense_targets

        return dense_targets(self[index])

    def object_views(self, object_id: str) -> range:
        """Global indices of the views of ``object_id`` alone (its scenes, pose by pose)."""
        k = [c.id for c in self.objects].index(object_id)
        return range(int(self._starts[k]), int(self._starts[k + 1]))

    def scene_views(self, scene_id: str) -> range:
        """Global indices of the views of clutter scene ``scene_id``."""
        k = len(self.objects) + [c.id for c in self.scenes].index(scene_id)
        return range(int(self._starts[k]), int(self._starts[k + 1]))

    def object_group(self, object_id: str) -> zarr.Group:
        """The zarr group of a committed object's annotation: its record's scalars in its
        attributes, its arrays (mesh, poses, grasps, hinge) packed
        (:func:`storage.packed.packed_arrays` gives them by name)."""
        return zarr.open_group(self.store, path=object_path(object_id), mode="r")

    def scene_group(self, group_id: str) -> zarr.Group:
        """The scene group of a committed task (an object's scenes, or a clutter scene's):
        its scenes' poses, grasp flags and views' small tables packed
        (:func:`storage.packed.packed_arrays`), its images (N, 2, H, W) and label rows."""
        return self._handle(scene_path(group_id)).group

    def split(
        self, seed: int, fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)
    ) -> dict[str, np.ndarray]:
        """Train/val/test view indices, whole objects to one split (seeded shuffle of ids).

        A scene goes to the most held-out split of any of its objects (test before val
        before train), so that no object of a val or test view is seen in training."""
        if len(fractions) != 3 or abs(sum(fractions) - 1.0) > 1e-9 or min(fractions) < 0:
            raise ValueError(
                f"fractions must be three non-negative numbers summing to 1, got {fractions}"
            )
        ids = sorted(c.id for c in self.objects)
        order = np.random.default_rng(seed).permutation(len(ids))
        bounds = np.round(np.cumsum(fractions) * len(ids)).astype(int)
        parts = np.split(order, bounds[:-1])
        out: dict[str, list[np.ndarray]] = {}
        for name, part in zip(("train", "val", "test"), parts, strict=True):
            views = [
                np.arange(r.start, r.stop)
                for r in (self.object_views(ids[k]) for k in sorted(part))
            ]
            out[name] = views
        rank = {ids[k]: r for r, part in enumerate(parts) for k in part}
        for scene in self.scenes:
            r = max(rank.get(oid, 0) for oid in scene.object_ids)
            found = self.scene_views(scene.id)
            out[("train", "val", "test")[r]].append(np.arange(found.start, found.stop))
        return {
            name: np.concatenate(v) if v else np.zeros(0, dtype=np.int64) for name, v in out.items()
        }

    def _open_group(self, path: str) -> _Views:
        return _Views(self.store, path)


def open_dataset(
    url: str | Path, reuse_memory: bool = True, cached_groups: int = 1024, **storage_options: Any
) -> Dataset:
    """Open a store written by gpnet-datagen for reading; only committed objects are seen.

    With ``reuse_memory`` (the default), glibc's allocator keeps freed memory for the next
    view's arrays (:func:`storage.allocator.keep_freed_memory`): a view reads about 1.5 times
    as fast, and the process may hold up to 64 MB more than it uses.

    ``cached_groups`` objects and scenes are kept open, the most recently read (about 50 kB
    each, 130 kB for an object of 500 views): opening one takes about 5 ms, five times a view's
    read, so a shuffled epoch over more groups than this reopens one at most views."""
    if reuse_memory:
        keep_freed_memory()
    try:
        store = open_store(url, read_only=True, **storage_options)
        manifest = read_manifest(store)
    except FileNotFoundError as err:
        raise FileNotFoundError(f"{url} is not a gpnet-datagen store: it does not exist") from err
    if manifest is None:
        raise FileNotFoundError(f"{url} is not a gpnet-datagen store (no run manifest)")
    check_schema(url, manifest)
    if cached_groups < 1:
        raise ValueError(f"cached_groups must be >= 1, got {cached_groups}")
    return Dataset(store, manifest, read_commits(store), cached_groups)


def check_schema(url: str | Path, manifest: RunManifest) -> None:
    """``StoreError`` for a store of another layout than this version reads, naming both."""
    if manifest.schema_version != SCHEMA_VERSION:
        raise StoreError(
            f"{url} holds store schema {manifest.schema_version}; this version of "
            f"gpnet-datagen reads schema {SCHEMA_VERSION} (since schema 6 a view's depth and "
            "instance map are one array, images): regenerate the store with this "
            "version, or read it with the version that made it"
        )


def manifest_json(dataset: Dataset) -> str:
    return json.dumps(dataset.manifest.model_dump(mode="json"), indent=1)
