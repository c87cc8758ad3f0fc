"""Writing a run's store: the root manifest once, then one task's output at a time,
committed last.

Each task (an object's: its annotation and a scene per stable pose; a clutter scene's: its
scene) is written by exactly one worker into its own groups (its own chunks and shards, so no
two tasks ever share a file), and becomes visible only when its commit file is written, in a
single atomic operation, after every array. A re-run first removes the commit, then the
groups, then writes the same bytes again.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any, Literal

import numpy as np
import zarr
from zarr.abc.store import Store

from gpnet_datagen.schemas.config import RunConfig
from gpnet_datagen.schemas.manifest import SCHEMA_VERSION, ArrayDigest, Commit, RunManifest
from gpnet_datagen.schemas.records import (
    GRASP_ARRAYS,
    HINGE_ARRAYS,
    SETTLE_ARRAYS,
    ObjectAnnotation,
)
from gpnet_datagen.schemas.scenes import SceneRecord, pack_free, pose_scenes
from gpnet_datagen.schemas.sources import CatalogueInfo
from gpnet_datagen.schemas.views import ViewRecord
from gpnet_datagen.storage.chunks import array_blobs, array_metadata, group_metadata_document
from gpnet_datagen.storage.encoded_views import IMAGE_ARRAYS, ROW_TABLES, EncodedViews
from gpnet_datagen.storage.layout import (
    COMMIT_ATTRIBUTE,
    COMMITS,
    IMAGE_CHANNELS,
    IMAGES_SHARD,
    LEASE_KEY,
    OBJECTS,
    PACK_ATTRIBUTE,
    PACKED,
    ROOT_KEY,
    ROW_CHUNK,
    SCENES,
    commit_key,
    commit_prefix,
    group_metadata,
    object_path,
    scene_path,
)
from gpnet_datagen.storage.packed import pack
from gpnet_datagen.storage.software import package_version, software_versions
from gpnet_datagen.storage.store import (
    delete_key,
    delete_prefix,
    disk_full,
    free_bytes,
    get_bytes,
    list_prefix,
    open_store,
    set_bytes,
    set_many,
)


class StoreError(ValueError):
    """The store cannot be used as asked (another run's config, not a store, unwritable)."""


class StoreFull(StoreError):
    """The filesystem of a store (or of a file a run writes) has no space left; ``free`` is
    what it has free, in bytes (None where it cannot be told). What the run committed is
    sound, and ``--resume`` finishes it once space is freed."""

    def __init__(self, message: str, free: int | None = None) -> None:
        super().__init__(message)
        self.free = free


def store_full(url: str | Path, err: OSError) -> StoreFull:
    """The :class:`StoreFull` of a run on ``url`` that met ``err`` (no space left): one line
    naming the store and the space its filesystem has free, and the file that could not be
    written where it lies elsewhere (a worker's temporary folder, a collision cache)."""
    free = free_bytes(url)
    told = f"{_size(free)} free" if free is not None else "no space left"
    root = os.path.abspath(str(url).removeprefix("file://"))
    filename = os.path.abspath(str(err.filename)) if err.filename else root
    if "://" in str(url).removeprefix("file://") or os.path.commonpath([filename, root]) == root:
        return StoreFull(
            f"the store {url} is full ({told} on its filesystem): free space and run again "
            "with --resume",
            free,
        )
    return StoreFull(
        f"no space left to write {err.filename} (the store {url} has {told}): free space and "
        "run again with --resume",
        free,
    )


def _size(n: int) -> str:
    """Bytes in words: 0 B, 12 kB, 3.4 MB, 1.2 GB (powers of 1000)."""
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}" if n < 10 * scale else f"{n / scale:.0f} {unit}"
    return f"{n} B"


def refuse_foreign(store: Store, url: str | Path) -> None:
    """``StoreError`` unless the location of a store not yet made holds nothing, or only a
    run's lease (a fresh run takes it first): never write into someone else's files."""
    if get_bytes(store, "zarr.json") is not None:
        raise StoreError(f"{url} is a zarr store but not one of gpnet-datagen")
    foreign = [key for key in list_prefix(store, "") if key != LEASE_KEY]
    if foreign:
        raise StoreError(
            f"{url} is not empty and holds no run ({foreign[0]}, ...): choose a new location"
        )


def create_store(
    url: str | Path,
    config: RunConfig,
    seed: int,
    catalogue: CatalogueInfo | None = None,
    **storage_options: Any,
) -> Store:
    """Create the store at ``url`` with its manifest, or reopen one made with the same config,
    seed and (where both name one) catalogue; refuse, saying why, a store of another run."""
    store = open_store(url, retry=config.storage.retry, **storage_options)
    manifest = RunManifest(
        package_version=package_version(),
        seed=seed,
        config=config,
        config_digest=config.digest(),
        catalogue=catalogue,
        software=software_versions(),
    )
    existing = read_manifest(store)
    if existing is not None:
        check_same_run(url, existing, config, seed, catalogue)
        return store
    refuse_foreign(store, url)
    root = zarr.open_group(store, mode="a")  # never "w": that would clear the location
    root.attrs[ROOT_KEY] = manifest.model_dump(mode="json")
    for name in (OBJECTS, COMMITS, SCENES):
        root.create_group(name)
    return store


def check_same_run(
    url: str | Path,
    existing: RunManifest,
    config: RunConfig,
    seed: int,
    catalogue: CatalogueInfo | None = None,
) -> None:
    """Refuse, saying why, to go on with ``existing``'s store under another schema, config,
    seed, catalogue or software (what a resume must keep)."""
    if existing.schema_version != SCHEMA_VERSION:
        raise StoreError(
            f"{url} was written with store schema {existing.schema_version}; this version "
            f"of gpnet-datagen writes schema {SCHEMA_VERSION}: choose a new location"
        )
    digest = config.digest()
    if existing.config_digest != digest or existing.seed != seed:
        raise StoreError(
            f"{url} holds a run with config {existing.config_digest[:12]} and seed "
            f"{existing.seed}, not {digest[:12]} and {seed}"
        )
    check_catalogue(url, existing, catalogue)
    check_software(url, existing)


def check_catalogue(
    url: str | Path, existing: RunManifest, catalogue: CatalogueInfo | None
) -> None:
    """Refuse to go on with ``catalogue`` a store made from another one (where both name
    one), saying which."""
    old = existing.catalogue
    if old is not None and catalogue is not None and old != catalogue:
        raise StoreError(
            f"{url} was made from another catalogue ({old.spec or 'the embedded default'}: "
            f"{old.entries} entries, listing {old.listing_sha256[:12]}), not "
            f"{catalogue.spec or 'the embedded default'} ({catalogue.entries} entries, "
            f"listing {catalogue.listing_sha256[:12]}); resume it with that catalogue"
        )


def check_software(url: str | Path, existing: RunManifest) -> None:
    """Refuse to add to ``existing``'s store under other software than made it, naming each
    package that differs and both versions: one store never mixes the bytes of two versions
    of its geometry stack."""
    if existing.software is None:
        raise StoreError(
            f"{url} was made before stores recorded the software that made them, so this "
            "run cannot tell whether its versions match: choose a new location"
        )
    moved = existing.software.differences(software_versions())
    if moved:
        raise StoreError(
            f"{url} was made with other software than is installed here: {'; '.join(moved)}. "
            "Install the store's versions (datagen info lists them) or choose a new location"
        )


def check_writer_software(store: Store, url: str | Path) -> None:
    """:func:`check_software` for a task about to write into ``store``: a worker of a cluster
    node with other software installed than the driver's writes nothing."""
    manifest = read_manifest(store)
    if manifest is not None and manifest.software is not None:
        check_software(url, manifest)


def read_manifest(store: Store) -> RunManifest | None:
    """The run manifest of a store, or ``None`` where it holds none; ``StoreError`` where its
    root ``zarr.json`` is not JSON or its manifest does not validate (a damaged store)."""
    raw = get_bytes(store, "zarr.json")
    if raw is None:
        return None
    try:
        attrs = json.loads(raw).get("attributes", {})
        return RunManifest.model_validate(attrs[ROOT_KEY]) if ROOT_KEY in attrs else None
    except (ValueError, AttributeError) as err:  # JSON and pydantic errors are ValueErrors
        brief = " ".join(str(err).split())[:300]
        raise StoreError(f"the store's zarr.json is damaged: {brief}") from err


def write_object(
    store: Store,
    record: ObjectAnnotation,
    views: Iterable[ViewRecord] | EncodedViews,
    on_array: Callable[[str], None] | None = None,
    fence: Callable[[], None] | None = None,
) -> Commit:
    """Replace the object's output with its annotation ``record``, its scenes (it alone in
    each stable pose on the run's table: :func:`schemas.scenes.pose_scenes`) and their
    ``views``, then commit.

    ``views`` may be a generator: each view is encoded as it comes (see
    :class:`EncodedViews`), and nothing of the object's old output is removed before the
    last one is in. ``on_array`` is called with each array's name once it is written
    (progress, fault tests). ``fence()`` runs before the old output is removed and before the
    commit, and raises where this writer may no longer write (the run lost its lease).
    """
    oid = record.object_id
    manifest = read_manifest(store)
    if manifest is None:
        raise StoreError("write_object: the store has no run manifest (create_store first)")
    scenes = pose_scenes(record, manifest.config.annotation.table.top_z)
    views = _encoded(oid, views)
    _fenced(fence)
    with _given_back_when_full(store, oid, fence):
        _uncommit(store, oid)
        scalars = _scalars(record)
        annotation = _write_group(
            store, object_path(oid), ("record", scalars), _object_arrays(record), None, on_array
        )
        group, counts = _write_scenes(store, oid, scenes, views, on_array)
        return _commit_object(store, record, annotation | group, counts, scalars, fence)


def _commit_object(
    store: Store,
    record: ObjectAnnotation,
    arrays: dict[str, ArrayDigest],
    counts: dict[str, Any],
    scalars: dict[str, Any],
    fence: Callable[[], None] | None,
) -> Commit:
    """Write the object's commit, the last of its files, once ``fence`` lets it."""
    oid = record.object_id
    commit = Commit(
        id=oid,
        kind="object",
        status="ok",
        source=record.source,
        checksum=record.checksum,
        stable_poses=len(record.stable_poses),
        dropped_poses=record.dropped_poses,
        extent=record.extent,
        size_cap=record.size_cap,
        grasps=len(record.grasps),
        mode="single",
        object_ids=(oid,),
        requested=1,
        **counts,
        arrays=arrays,
        record_sha256=scalars_digest(scalars),
        software_sha256=software_versions().digest(),
    )
    _fenced(fence)
    _write_commit(store, commit)
    return commit


def write_scene(
    store: Store,
    record: SceneRecord,
    views: Iterable[ViewRecord] | EncodedViews,
    on_array: Callable[[str], None] | None = None,
    fence: Callable[[], None] | None = None,
) -> Commit:
    """Replace a clutter scene's output with ``record`` and its ``views``, then commit (the
    protocol of :func:`write_object`, ``fence`` included)."""
    sid = record.scene_id
    views = _encoded(sid, views)
    _fenced(fence)
    with _given_back_when_full(store, sid, fence):
        _uncommit(store, sid)
        group, counts = _write_scenes(store, sid, [record], views, on_array)
        commit = Commit(
            id=sid,
            kind="scene",
            status="ok",
            mode=record.mode,
            support=record.support,
            object_ids=record.object_ids,
            requested=record.requested,
            removed=len(record.removed),
            **counts,
            arrays=group,
            software_sha256=software_versions().digest(),
        )
        _fenced(fence)
        _write_commit(store, commit)
    return commit


def write_failure(
    store: Store,
    task_id: str,
    kind: Literal["object", "scene"],
    reason: str,
    message: str,
    source: str = "",
    support: str = "table",
    fence: Callable[[], None] | None = None,
) -> Commit:
    """Record a rejected object or a scene that could not be composed: a commit with its
    reason and no arrays."""
    _fenced(fence)
    _uncommit(store, task_id)
    commit = Commit(
        id=task_id,
        kind=kind,
        status="failed",
        source=source,
        support=support,
        reason=reason,
        message=message,
        software_sha256=software_versions().digest(),
    )
    _write_commit(store, commit)
    return commit


@contextlib.contextmanager
def _given_back_when_full(
    store: Store, task_id: str, fence: Callable[[], None] | None
) -> Iterator[None]:
    """Where the store fills up while a task writes, remove what it wrote (never committed)
    before the error goes on: the space is the store's again, and the store holds no
    half-written task. Not once the run has lost its lease (the run that took over may be
    writing the same task)."""
    try:
        yield
    except OSError as err:
        if disk_full(err) is not None:
            with contextlib.suppress(Exception):
                _fenced(fence)
                _uncommit(store, task_id)
        raise


def _write_scenes(
    store: Store,
    gid: str,
    scenes: list[SceneRecord],
    views: EncodedViews,
    on_array: Callable[[str], None] | None,
) -> tuple[dict[str, ArrayDigest], dict[str, Any]]:
    """Write the scene group ``gid``: its scenes and their views; the digests of its arrays
    and the counts its commit records."""
    if any(not 0 <= i < len(scenes) for i in views.scene_indices()):
        raise ValueError(f"{gid}: a view of a scene the group does not hold")
    scalars = [scene_scalars(s) for s in scenes]
    digests = _write_group(
        store, scene_path(gid), ("scenes", scalars), _scene_arrays(scenes), views, on_array
    )
    counts = views.counts() | {"scenes": len(scenes), "scenes_sha256": scalars_digest(scalars)}
    return digests, counts


def _encoded(gid: str, views: Iterable[ViewRecord] | EncodedViews) -> EncodedViews:
    """The views encoded (refusing, before anything is removed, views of another group)."""
    if isinstance(views, EncodedViews):
        if views.group_id != gid:
            raise ValueError(f"views of another object or scene given with {gid}")
        return views
    return EncodedViews.of(gid, views)


def write_arrays(
    store: Store, path: str, attribute: tuple[str, Any], arrays: dict[str, np.ndarray]
) -> None:
    """Write the group at ``path`` with ``attribute`` and ``arrays`` (names without '/'),
    each an array of its own of one whole chunk (a cache entry, shared by versions of this
    package: written over where it was, never committed)."""
    delete_prefix(store, path)
    files = {"zarr.json": group_metadata_document({attribute[0]: attribute[1]})}
    for name, a in arrays.items():
        chunks = _whole(a)[1]
        files[f"{name}/zarr.json"] = array_metadata(a.shape, a.dtype, chunks, None)
        files |= {f"{name}/{key}": blob for key, blob in array_blobs(a, chunks, None)}
    set_many(store, {f"{path}/{key}": data for key, data in files.items()})


def _write_group(
    store: Store,
    path: str,
    attribute: tuple[str, Any],
    arrays: dict[str, np.ndarray],
    views: EncodedViews | None,
    on_array: Callable[[str], None] | None,
) -> dict[str, ArrayDigest]:
    """Write the group at ``path``: its scalars as one attribute, its own small ``arrays``
    and its views' small tables packed into one array (:mod:`storage.packed`, the index in
    the group's attributes), and the views' images and label rows as arrays of their
    own, if any (the images (N, 2, H, W) uint16: a view's depth steps and instance map a
    chunk each, end to end in the one shard); the digest of each array, packed or not, by
    its path in the store.

    Every array's files are the ones zarr would write (their metadata made by zarr, their
    chunks by :mod:`storage.chunks`) but the images shard, whose chunks lie view by view (a
    view's two end to end: one range read) where zarr-python would lay them in Morton
    order; its index locates each, so zarr reads it the same. The group's ``zarr.json`` is
    compact JSON, all written
    directly: the group's metadata with the packed array in one batch, then the views'
    arrays in another. ``on_array`` is called with each array's name (a packed one's
    too) once the array holding it is written."""
    small = dict(arrays)
    rows: dict[str, tuple] = {}
    specs: dict[str, tuple] = {}
    if views is not None:
        tables = views.arrays()
        for name in ROW_TABLES:
            table = tables.pop(name)
            row_shard = -(-max(len(table), 1) // ROW_CHUNK) * ROW_CHUNK
            rows[name] = (table, (ROW_CHUNK, table.shape[1]), (row_shard, table.shape[1]))
        small |= tables
        n, h, w = views.image_shape()  # the images: (N, 2, H, W), a chunk a view's channel
        c = IMAGE_CHANNELS
        image = ((1, 1, max(h, 1), max(w, 1)), (max(n, 1), c, max(h, 1), max(w, 1)))
        for name in IMAGE_ARRAYS:
            specs[name] = ((n, c, h, w), np.dtype(np.uint16), *image)
    blob, index = pack(small)
    whole = _whole(blob)
    specs = {PACKED: (blob.shape, blob.dtype, whole[1], None)} | specs
    specs |= {name: (a.shape, a.dtype, chunks, shard) for name, (a, chunks, shard) in rows.items()}
    metadata = _metadata(attribute, index, specs)
    first = {key: metadata[key] for key in ("zarr.json", f"{PACKED}/zarr.json")}
    first |= {f"{PACKED}/{key}": b for key, b in array_blobs(blob, whole[1], None)}
    set_many(store, {f"{path}/{key}": data for key, data in first.items()})
    digests = {f"{path}/{name}": digest(a) for name, a in small.items()}
    if on_array is not None:
        for name in small:
            on_array(name)
    if views is None:
        return digests
    files: dict[str, bytes] = {}
    shards = views.image_shards() if len(views) else {}
    for name in IMAGE_ARRAYS:
        files[f"{name}/zarr.json"] = metadata[f"{name}/zarr.json"]
        if name in shards:
            files[f"{name}/{IMAGES_SHARD}"] = shards[name]
        digests[f"{path}/{name}"] = ArrayDigest(
            shape=specs[name][0], dtype="uint16", stored_crc32c=f"{views.crc32c[name]:08x}"
        )
    for name, (table, chunks, shard_shape) in rows.items():
        files[f"{name}/zarr.json"] = metadata[f"{name}/zarr.json"]
        files |= {f"{name}/{key}": b for key, b in array_blobs(table, chunks, shard_shape)}
        digests[f"{path}/{name}"] = digest(table)
    set_many(store, {f"{path}/{key}": data for key, data in files.items()})
    if on_array is not None:
        for name in (*IMAGE_ARRAYS, *rows):
            on_array(name)
    return digests


def _metadata(
    attribute: tuple[str, Any], index: dict[str, Any], specs: dict[str, tuple]
) -> dict[str, bytes]:
    """Every ``zarr.json`` (keys relative to the group) of a group with ``attribute``, the
    packed ``index`` and arrays of ``specs`` (shape, dtype, chunks, shards; no subgroups):
    the group's as compact canonical JSON (:func:`storage.layout.group_metadata`: zarr's
    indented document took its pure-Python encoder 3 to 6 ms a group), the arrays' exactly
    the files zarr would write (:func:`storage.chunks.array_metadata`)."""
    attributes = {attribute[0]: attribute[1], PACK_ATTRIBUTE: index}
    out = {"zarr.json": group_metadata(attributes)}
    for name, spec in specs.items():
        out[f"{name}/zarr.json"] = array_metadata(*spec)
    return out


def scene_scalars(record: SceneRecord) -> dict[str, Any]:
    """The scene record's scalar fields as stored in its group's attributes."""
    return record.model_dump(
        mode="json",
        exclude={"T_world_object", "grasp_offsets", "free", "positive", "support_boxes"},
    )


def _scene_arrays(scenes: list[SceneRecord]) -> dict[str, np.ndarray]:
    """A group's scenes as CSR tables: scene s places rows objects[s]:objects[s + 1]."""
    placed = np.array([len(s.object_ids) for s in scenes], dtype=np.int64)
    sizes = np.concatenate([np.diff(s.grasp_offsets) for s in scenes]).astype(np.int64)
    boxes = [s.support_boxes for s in scenes]
    return {
        "scene/objects": _offsets(placed),
        "scene/T_world_object": np.concatenate([s.T_world_object for s in scenes]),
        "grasps/offsets": _offsets(sizes),
        "grasps/free": pack_free(np.concatenate([s.free for s in scenes])),
        "grasps/positive": np.concatenate([s.positive for s in scenes]),
        "support/offsets": _offsets(np.array([len(b) for b in boxes], dtype=np.int64)),
        "support/boxes": np.concatenate(boxes).reshape(-1, 2, 3),
    }


def _offsets(counts: np.ndarray) -> np.ndarray:
    return np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)


def _fenced(fence: Callable[[], None] | None) -> None:
    if fence is not None:
        fence()


def _write_commit(store: Store, commit: Commit) -> None:
    """Make the task's output visible: its commit group's metadata in a single write."""
    attributes = {COMMIT_ATTRIBUTE: commit.model_dump(mode="json")}
    set_bytes(store, commit_key(commit.id), group_metadata(attributes))


def scalars_digest(scalars: Any) -> str:
    """SHA-256 of a record's scalar attributes in canonical JSON."""
    text = json.dumps(scalars, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def digest(array: np.ndarray) -> ArrayDigest:
    data = np.ascontiguousarray(array)
    sha = hashlib.sha256(memoryview(data).cast("B") if data.size else b"").hexdigest()  # type: ignore[arg-type]
    return ArrayDigest(shape=data.shape, dtype=str(data.dtype), sha256=sha)


def _uncommit(store: Store, task_id: str) -> None:
    """Hide the task's output first, then remove what a previous attempt left."""
    delete_key(store, commit_key(task_id))
    delete_prefix(store, commit_prefix(task_id))
    delete_prefix(store, object_path(task_id))
    delete_prefix(store, scene_path(task_id))


def _scalars(record: ObjectAnnotation) -> dict[str, Any]:
    return {
        "object_id": record.object_id,
        "source": record.source,
        "checksum": record.checksum,
        "seed": record.seed,
        "config_digest": record.config_digest,
        "scale": record.scale,
        "source_scale": record.source_scale.tolist(),
        "center_of_mass": record.center_of_mass.tolist(),
        "volume": record.volume,
        "width": record.width,
        "extent": record.extent,
        "size_cap": record.size_cap,
        "source_pieces": record.source_pieces,
        "quality_threshold": record.quality_threshold,
        "hinge_step_deg": record.hinge.step_deg,
        "dropped_poses": record.dropped_poses,
        "collision_method": record.collision.method,
        "collision_outward_error": record.collision.outward_error,
        "collision_volume_ratio": record.collision.volume_ratio,
    }


def _whole(array: np.ndarray) -> tuple[np.ndarray, tuple[int, ...], None]:
    return array, tuple(max(n, 1) for n in array.shape), None


def _object_arrays(record: ObjectAnnotation) -> dict[str, np.ndarray]:
    out = {
        "mesh/vertices": record.vertices,
        "mesh/faces": record.faces,
        "stable_poses/transforms": record.stable_poses.transforms,
        "stable_poses/probabilities": record.stable_poses.probabilities,
        "collision/vertices": record.collision.vertices,
        "collision/offsets": record.collision.offsets,
    }
    if record.settle is not None:
        for name in SETTLE_ARRAYS:
            out[f"settle/{name}"] = getattr(record.settle, name)
    for name in GRASP_ARRAYS:
        out[f"grasps/{name}"] = getattr(record.grasps, name)
    for name in HINGE_ARRAYS:
        out[f"hinge/{name}"] = getattr(record.hinge, name)
    return out
