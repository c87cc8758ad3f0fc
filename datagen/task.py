"""The per-object and per-scene tasks: compute, render views, validate, write and commit."""

from __future__ import annotations

import hashlib
import logging
import os
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gpnet_datagen.datagen.collision_pieces import cached_decomposer, exact_collision
from gpnet_datagen.datagen.lease import holder_fence
from gpnet_datagen.render import iter_views
from gpnet_datagen.schemas import MeshError
from gpnet_datagen.schemas.config import RunConfig
from gpnet_datagen.schemas.errors import SceneError, SourceUnavailable
from gpnet_datagen.schemas.manifest import Commit
from gpnet_datagen.schemas.records import ObjectAnnotation
from gpnet_datagen.schemas.sources import CatalogueEntry, SourceBundle
from gpnet_datagen.storage.allocator import keep_freed_memory, opencv_threads
from gpnet_datagen.storage.collision_cache import CacheUse
from gpnet_datagen.storage.encoded_views import EncodedViews
from gpnet_datagen.storage.store import get_bytes, open_store
from gpnet_datagen.storage.writer import check_writer_software, write_failure, write_object
from gpnet_datagen.workers import annotate_object
from gpnet_datagen.workers.hands.hand import HandModel
from gpnet_datagen.workers.hands.hand_source import HandFiles, hand_from_files
from gpnet_datagen.workers.mesh.mesh_io import read_bundle

if TYPE_CHECKING:
    from gpnet_datagen.workers.scenes.clutter_scene import AnnotatedObjects

log = logging.getLogger(__name__)


def process_object(
    source: SourceBundle | CatalogueEntry,
    object_id: str,
    config: RunConfig,
    seed: int,
    url: str,
    storage_options: dict[str, Any] | None = None,
    source_options: dict[str, Any] | None = None,
    lease_owner: str | None = None,
    hand_files: HandFiles | None = None,
    cache_use: CacheUse | None = None,
) -> Commit:
    """Everything for one object, ending in its commit; a mesh error is committed as a
    failure with its reason, any other error propagates (so that the task is retried), a
    store that does not answer within ``config.storage.retry``'s deadline included.

    ``source`` is the object's bytes (read by the driver) or, for a source at a URL every node
    reaches, its catalogue entry, read here with ``source_options``. This worker never opens a
    path of the driver's disk, and a source it cannot read completely is a task error
    (:class:`SourceUnavailable`), never a verdict on the mesh. With ``lease_owner`` (the
    driver's), nothing is removed or committed once that run no longer holds the lease.
    ``hand_files`` are the gripper's robot description as the driver read it (SPEC §12).
    ``cache_use`` counts what the task asked of the shared collision cache.

    The worker keeps freed memory for the next view (:func:`storage.allocator.
    keep_freed_memory`): a view's depth, instance map and rays, dropped before the next
    view's, were otherwise given back to the system and faulted in again page by page (on
    the 2-core development machine over a hundred faults a view, about a tenth of its CPU).
    OpenCV runs in the task's thread only (:func:`storage.allocator.opencv_threads`):
    the task has one CPU."""
    ignore_interrupts()
    keep_freed_memory()
    opencv_threads(1)
    store = open_store(url, retry=config.storage.retry, **(storage_options or {}))
    check_writer_software(store, url)
    fence = holder_fence(store, lease_owner) if lease_owner else None
    fault = Fault.from_environment(object_id)
    bundle = fetch_source(source, source_options or {}, fault)
    try:
        hand = task_hand(config, hand_files)
        return _pipeline(store, bundle, object_id, config, seed, fault, fence, hand, cache_use)
    except MeshError as err:
        log.info("%s: rejected: %s", object_id, err)
        reason = str(err.reason)
        return write_failure(
            store, object_id, "object", reason, err.message, source=bundle.source, fence=fence
        )


@dataclass(frozen=True)
class TaskResult:
    """What a run's object task hands back: its commit, and what it asked of the shared
    collision cache (counted in the run's summary)."""

    commit: Commit
    cache: CacheUse


def object_task(*args: Any, **kwargs: Any) -> TaskResult:
    """:func:`process_object` (the same arguments) as a run's task: its commit and its use
    of the collision cache."""
    use = CacheUse()
    return TaskResult(process_object(*args, cache_use=use, **kwargs), use)


def scene_task(*args: Any, **kwargs: Any) -> TaskResult:
    """:func:`process_scene` (the same arguments) as a run's task: its commit and its use of
    the collision cache (the pieces of the objects whose hull certificate failed)."""
    use = CacheUse()
    return TaskResult(process_scene(*args, cache_use=use, **kwargs), use)


def shared_caches(config: RunConfig) -> list[Any]:
    """The shared collision cache of ``config.storage``, opened, if one is set."""
    url = config.storage.collision_cache
    if url is None:
        return []
    return [open_store(url, retry=config.storage.retry, **config.storage.options_for(url))]


def ignore_interrupts() -> None:
    """A worker ignores SIGINT from here on: a Ctrl-C in the terminal reaches every process
    of its group, Ray's workers included, and is the driver's to handle (it cancels the tasks
    and stops with status 130); a task that took it would fail as an error of its own. The
    driver cancels tasks with SIGKILL (``force=True``), never SIGINT."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def fetch_source(
    source: SourceBundle | CatalogueEntry, options: dict[str, Any], fault: Fault
) -> SourceBundle:
    """The source's bytes: as the task carried them, or read here from its URL."""
    if isinstance(source, SourceBundle):
        return source
    fault.at("reading")
    bundle = read_bundle(source.location, source.source, **options)
    if not bundle.complete():
        missing = bundle.main if bundle.main.data is None else bundle.mesh
        raise SourceUnavailable(f"this worker cannot read {missing.location if missing else ''}")
    return bundle


def task_hand(config: RunConfig, files: HandFiles | None) -> HandModel | None:
    """The gripper's hand from the files a task carries (None for the box model)."""
    hand = config.annotation.gripper.hand
    if hand is None:
        return None
    if files is None:
        raise ValueError("the gripper is a robot description but the task carries no hand files")
    return hand_from_files(hand, files)


def _pipeline(
    store, source, object_id, config, seed, fault, fence=None, hand=None, cache_use=None
) -> Commit:
    record = annotate_object(
        source,
        config.annotation,
        seed,
        object_id=object_id,
        # scenes settle on hulls and make the pieces only where their certificate fails
        # (SPEC §11a), through the collision cache: no stage of the annotation needs them
        exact_pieces=False,
        decomposer=cached_decomposer(shared_caches(config), cache_use),
        hand=hand,
    )
    log.info("%s: %d poses, %d grasps", object_id, len(record.stable_poses), len(record.grasps))
    fault.at("annotated")
    table_z = config.annotation.table.top_z
    # each view is encoded as it is rendered: the worker never holds an object's images
    views = EncodedViews.of(
        object_id, iter_views(record, config.cameras, config.render, seed, table_z)
    )
    log.info("%s: %d views rendered", object_id, len(views))
    fault.at("rendered")
    written = 0

    def on_array(name: str) -> None:
        nonlocal written
        written += 1
        if written == 8:  # half-way through the object's arrays
            fault.at("writing")

    commit = write_object(store, record, views, on_array, fence)
    log.info("%s: committed %d views, %d rows", object_id, commit.views, commit.label_rows)
    return commit


_KEPT: dict[tuple[str, bytes], AnnotatedObjects] = {}


def _annotated_objects(store: Any, url: str) -> AnnotatedObjects:
    """The annotations this worker process has read from the store at ``url`` for earlier
    scenes (reading one takes about 4 ms, its pieces' hulls 5-9 ms more), kept for the next
    scene.
    The key holds the digest of the store's manifest as well as its URL: a store made anew
    at the same place for another run is never served another run's objects. One store's
    objects are kept at a time."""
    import zarr

    from gpnet_datagen.storage.layout import object_path
    from gpnet_datagen.storage.records import object_record
    from gpnet_datagen.workers.scenes.clutter_scene import AnnotatedObjects

    def load(oid: str) -> ObjectAnnotation:  # through this task's store, never an older one
        return object_record(zarr.open_group(store, path=object_path(oid), mode="r"))

    key = (url, hashlib.sha256(get_bytes(store, "zarr.json") or b"").digest())
    if key not in _KEPT:
        _KEPT.clear()
        _KEPT[key] = AnnotatedObjects(load)
    _KEPT[key].load = load
    return _KEPT[key]


class Fault:
    """Opt-in fault injection for reliability tests: ``DATAGEN_FAULT=object:phase:marker``
    makes the worker running ``object`` kill itself (SIGKILL) at ``phase`` ("annotated",
    "rendered" or "writing"), once: it first creates the file ``marker``, and a retry that
    finds it carries on. A phase written ``<phase>+hold`` holds the worker there instead, once:
    it writes its process id and a newline into ``marker``, waits :attr:`HOLD` seconds (for a
    test to kill it, or its node), then carries on. Phase "reading" (a source at a URL)
    instead fails to read on every attempt, as a node that cannot reach the source would,
    adding a line to ``marker`` each time."""

    HOLD = 120.0

    def __init__(self, phase: str | None, marker: Path | None) -> None:
        self.phase, self.marker = phase, marker

    @classmethod
    def from_environment(cls, object_id: str) -> Fault:
        spec = os.environ.get("DATAGEN_FAULT", "")
        parts = spec.split(":", 2)
        if len(parts) == 3 and parts[0] == object_id:
            return cls(parts[1], Path(parts[2]))
        return cls(None, None)

    def at(self, phase: str) -> None:
        wanted, _, mode = (self.phase or "").partition("+")
        if phase != wanted or self.marker is None:
            return
        if phase == "reading":
            with self.marker.open("a") as attempts:
                attempts.write(f"{os.getpid()}\n")
            raise SourceUnavailable("fault injection: this worker cannot read the source")
        try:
            self.marker.touch(exist_ok=False)
        except FileExistsError:
            return
        if mode == "hold":
            log.warning("fault injection: holding this worker at %s", phase)
            self.marker.write_text(f"{os.getpid()}\n")
            time.sleep(self.HOLD)
            return
        log.warning("fault injection: killing this worker at %s", phase)
        os.kill(os.getpid(), signal.SIGKILL)


def process_scene(
    scene_id: str,
    object_ids: list[str],
    config: RunConfig,
    seed: int,
    url: str,
    storage_options: dict[str, Any] | None = None,
    lease_owner: str | None = None,
    hand_files: HandFiles | None = None,
    cache_use: CacheUse | None = None,
) -> Commit:
    """Everything for one scene, ending in its commit: its objects' annotations are read from
    the store (never through the driver), composed, settled, rendered, written. A scene that
    cannot be composed is committed as a failure with its reason; any other error propagates
    (so that the task is retried). ``cache_use`` counts what it asked of the shared
    collision cache. Freed memory is kept for the next view, as :func:`process_object`
    keeps it."""
    from gpnet_datagen.render.views import render_scene_views
    from gpnet_datagen.storage.writer import write_scene
    from gpnet_datagen.workers.scenes.clutter_scene import build_scene, support_kind

    ignore_interrupts()
    keep_freed_memory()
    opencv_threads(1)
    store = open_store(url, retry=config.storage.retry, **(storage_options or {}))
    check_writer_software(store, url)
    fence = holder_fence(store, lease_owner) if lease_owner else None
    fault = Fault.from_environment(scene_id)
    objects = _annotated_objects(store, url)
    shared = shared_caches(config)
    caches = [store, *shared]
    counted = cache_use if shared else None  # the summary counts the shared cache's use
    objects.pieces = lambda record: exact_collision(
        record, config.annotation.collision, caches, counted
    )
    written = 0

    def on_array(name: str) -> None:
        nonlocal written
        written += 1
        if written == 4:
            fault.at("writing")

    try:
        hand = task_hand(config, hand_files)
        scene, records = build_scene(scene_id, object_ids, objects, config, seed, hand=hand)
        fault.at("annotated")
        views = render_scene_views(
            scene, records, config.cameras, config.scenes, config.render, seed, config.furniture
        )
    except SceneError as err:  # no draw stood, or no head camera sees the region
        log.info("%s: not composed: %s", scene_id, err)
        support = support_kind(scene_id, config, seed)
        return write_failure(
            store, scene_id, "scene", err.reason, err.message, support=support, fence=fence
        )
    fault.at("rendered")
    commit = write_scene(store, scene, views, on_array, fence)
    log.info("%s: committed %d views, %d rows", scene_id, commit.views, commit.label_rows)
    return commit
