"""The Ray driver: one task per object, a bounded number in flight, resumable."""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gpnet_datagen.schemas.config import RunConfig
from gpnet_datagen.schemas.errors import SourceUnavailable
from gpnet_datagen.schemas.manifest import Commit, RunManifest
from gpnet_datagen.schemas.sources import CatalogueEntry, CatalogueInfo, SourceBundle
from gpnet_datagen.storage.collision_cache import CacheUse
from gpnet_datagen.storage.layout import check_object_ids, scene_id
from gpnet_datagen.storage.reader import check_schema, read_commits
from gpnet_datagen.storage.store import disk_full, open_store
from gpnet_datagen.storage.writer import (
    StoreError,
    check_catalogue,
    check_same_run,
    create_store,
    read_manifest,
    refuse_foreign,
    store_full,
)
from gpnet_datagen.workers.hands.hand_source import HandFiles, resolve_gripper, urdf_location
from gpnet_datagen.workers.hands.urdf import DescriptionError
from gpnet_datagen.workers.mesh.mesh_io import read_bundle

log = logging.getLogger(__name__)


@dataclass
class Tally:
    """What one phase of a run did: the objects' tasks, or the clutter scenes'. ``errors``
    lists tasks that failed for another reason than their input (they are not committed, so
    ``--resume`` tries them again); ``failures`` the rejected meshes or scenes not composed,
    committed with their reason. ``retried`` names, by cause (``retry_causes.CAUSES``), the
    tasks run again after an attempt that ended without a result (each task once a cause);
    ``collision_cache`` what the tasks that ended asked of the shared collision cache."""

    skipped: int = 0
    ok: int = 0
    failed: int = 0
    views: int = 0
    label_rows: int = 0
    positive_rows: int = 0
    failures: list[tuple[str, str]] = field(default_factory=list)
    errors: list[tuple[str, str]] = field(default_factory=list)
    retried: dict[str, list[str]] = field(default_factory=dict)
    collision_cache: CacheUse = field(default_factory=CacheUse)

    def count(self, commit: Commit) -> None:
        if commit.status == "ok":
            self.ok += 1
            self.views += commit.views
            self.label_rows += commit.label_rows
            self.positive_rows += commit.positive_rows
        else:
            self.failed += 1
            self.failures.append((commit.id, commit.reason))


@dataclass
class RunSummary:
    """What a run did, phase by phase; ``transports`` counts the sources submitted as bytes
    and as URLs the workers read; ``scenes_waiting`` says why no scene was started."""

    url: str
    objects: Tally = field(default_factory=Tally)
    scenes: Tally = field(default_factory=Tally)
    seconds: float = 0.0
    transports: dict[str, int] = field(default_factory=lambda: {"bytes": 0, "url": 0})
    scenes_waiting: str = ""

    @property
    def errors(self) -> list[tuple[str, str]]:
        """Every task error of the run, objects' then scenes'."""
        return self.objects.errors + self.scenes.errors


def is_local(url: str) -> bool:
    """Whether ``url`` is a path on this machine's disk (or a ``file://`` URL)."""
    return "://" not in url or url.startswith("file://")


def check_output(
    url: str,
    resume: bool,
    catalogue: CatalogueInfo | None = None,
    config: RunConfig | None = None,
    seed: int | None = None,
    **storage_options: Any,
) -> None:
    """Refuse, before Ray starts, an output that is a file or cannot be made (a path under a
    file, a folder that takes no files), that lives in this process's memory (workers are
    other processes), that holds a run while ``resume`` is not set, one made from another
    catalogue, config, seed or software, or one another run is writing. Reads only, but for a
    folder made and removed at once to see that the parent takes one: nothing of the store is
    written before the lease is held."""
    if url.startswith("memory://"):
        raise StoreError(
            f"{url}: a memory:// store lives in one process; Ray workers cannot write it"
        )
    path = Path(url.removeprefix("file://")) if is_local(url) else None
    if path is not None and path.exists() and not path.is_dir():
        raise StoreError(f"{url} exists and is a file, not a store")
    if path is not None and not path.exists():
        _check_creatable(url, path)
        return
    retry = config.storage.retry if config is not None else None
    store = open_store(url, retry=retry, **storage_options)
    existing = read_manifest(store)
    if existing is None:
        refuse_foreign(store, url)  # before the lease is written into someone's folder
        return
    check_schema(url, existing)
    if not resume:
        raise StoreError(_held_run(store, url, existing))
    if config is not None and seed is not None:
        check_same_run(url, existing, config, seed, catalogue)
    else:
        check_catalogue(url, existing, catalogue)
    from gpnet_datagen.datagen.lease import Lease

    Lease(store).refuse_if_held()


def _check_creatable(url: str, path: Path) -> None:
    """Refuse a local output that cannot be made: under a file, or in a folder that takes no
    new folder (read-only, /proc)."""
    import tempfile

    parent = path.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise StoreError(f"cannot make {url}: {parent} is a file, not a folder")
    try:
        Path(tempfile.mkdtemp(prefix=".datagen-check-", dir=parent)).rmdir()
    except OSError as err:
        if disk_full(err) is not None:
            raise  # said as a full store (:func:`stopped_when_full`)
        raise StoreError(f"cannot make {url}: {parent} takes no new folder ({err})") from None


def _held_run(store: Any, url: str, manifest: RunManifest) -> str:
    """Why a run without --resume refuses ``url``: a complete run (--resume would compute
    nothing) or an unfinished one, with how far it got."""
    commits = read_commits(store)
    objects = sum(c.kind == "object" for c in commits)
    scenes = len(commits) - objects
    wanted = manifest.catalogue.entries if manifest.catalogue is not None else None
    done = f"{objects} objects" + (f" of {wanted}" if wanted is not None else "")
    if manifest.config.scenes.count:
        done += f" and {scenes} of {manifest.config.scenes.count} scenes"
    if wanted is not None and objects >= wanted and scenes >= manifest.config.scenes.count:
        return (
            f"{url} already holds a complete run ({done} committed): --resume would compute "
            "nothing; choose another --output for a new run"
        )
    return f"{url} already holds an unfinished run ({done} committed); pass --resume to finish it"


def check_cluster_output(url: str, nodes: int, shared_filesystem: bool) -> None:
    """Refuse a local output on a cluster of several nodes: each node would write its
    objects to its own disk, and the store on the driver's would miss them."""
    if nodes > 1 and is_local(url) and not shared_filesystem:
        raise StoreError(
            f"{url} is a local path, but the cluster has {nodes} nodes: each would write to its "
            "own disk. Write to an object store (--output s3://bucket/run.zarr) or, if every "
            "node mounts this path (NFS and the like), pass --shared-filesystem"
        )


def run(
    entries: list[CatalogueEntry],
    ids: list[str],
    config: RunConfig,
    seed: int,
    url: str,
    *,
    catalogue: CatalogueInfo | None = None,
    resume: bool = False,
    num_cpus: int | None = None,
    address: str | None = None,
    shared_filesystem: bool = False,
    progress: bool = True,
    max_retries: int = 3,
    max_calls: int = 25,
    verbose: bool = False,
    lease_timeout: float = 60.0,
) -> RunSummary:
    """Annotate, render and write every catalogue entry not yet committed in the store at
    ``url``; ``catalogue`` is recorded in the manifest, and a resume with another refused.
    Then, with ``config.scenes.count`` > 0, compose, render and write every scene not yet
    committed, drawn from the objects annotated (SPEC §9): only once every object is
    committed, so that the draws never depend on which tasks failed.

    In a process that already holds Ray (a notebook's, a test's ``ray.init``), the run uses
    that Ray as it is (``num_cpus`` and ``address`` unused) and leaves it running.

    A task whose node or worker dies, whose worker cannot read its source, or that finds the
    store unreachable past ``config.storage.retry``'s deadline, is retried ``max_retries``
    times (by this driver, which counts them in the summary), then reported as a task error
    (never committed); worker processes are replaced after ``max_calls`` objects. The run's
    lease on the store expires ``lease_timeout`` s after its last renewal (every
    ``lease_timeout / 4`` s): how long a run waits for a driver that vanished from another
    host (:class:`Lease`). A run that finds no space left in the store stops with
    :class:`StoreFull` (see :func:`stopped_when_full`)."""
    import ray

    from gpnet_datagen.datagen.lease import Lease
    from gpnet_datagen.datagen.task import object_task, scene_task

    start = time.perf_counter()
    check_object_ids(ids)  # before anything starts: each id is a folder of the store
    # the gripper's robot description, read and checked before anything starts (SPEC §12):
    # its identity goes into the manifest, its files travel with every task
    config, hand_files = resolve_run_gripper(config)
    options = config.storage.options_for(url)
    with stopped_when_full(url):
        check_output(url, resume, catalogue, config, seed, **options)
        summary = RunSummary(url=url)
        joined = ray.is_initialized()  # a Ray this process already holds: used as it is
        own_ray = not joined and address is None and not os.environ.get("RAY_ADDRESS")
        cancel = not own_ray
        if not joined:
            _start_ray(ray, num_cpus, address, verbose)
        try:
            alive = sum(1 for node in ray.nodes() if node.get("Alive"))
            check_cluster_output(url, alive, shared_filesystem)
            lease = Lease(
                open_store(url, retry=config.storage.retry, **options), timeout=lease_timeout
            )
            lease.acquire(keep_alive=True)  # before anything is written to the store
            try:
                store = create_store(url, config, seed, catalogue, **options)
                done = {c.id for c in read_commits(store) if c.kind == "object"}
                pending = [(e, i) for e, i in zip(entries, ids, strict=True) if i not in done]
                summary.objects.skipped = len(entries) - len(pending)
                if pending:
                    # a fresh worker process every ``max_calls`` objects bounds what pybullet,
                    # trimesh and embree may keep between objects
                    task = ray.remote(max_retries=0, max_calls=max_calls)(object_task)
                    cap = max(2, 2 * int(ray.cluster_resources().get("CPU", 1)))
                    hand_ref = None if hand_files is None else ray.put(hand_files)
                    submit = _Submitter(
                        ray, task, config, seed, url, options, summary, lease.owner, hand_ref
                    )
                    _drive(
                        ray, submit, pending, cap, summary, progress, lease.check, cancel,
                        max_retries,
                    )  # fmt: skip
                if config.scenes.count:
                    remote_scene = ray.remote(max_retries=0, max_calls=max_calls)(scene_task)
                    phase = _ScenePhase(
                        ray=ray,
                        task=remote_scene,
                        store=store,
                        config=config,
                        seed=seed,
                        url=url,
                        options=options,
                        cap=max(2, 2 * int(ray.cluster_resources().get("CPU", 1))),
                        summary=summary,
                        lease=lease,
                        progress=progress,
                        cancel=cancel,
                        hand_files=None if hand_files is None else ray.put(hand_files),
                        max_retries=max_retries,
                    )
                    _run_scenes(phase)
            finally:
                lease.release()
        finally:
            if own_ray:
                ray.shutdown()
            summary.seconds = time.perf_counter() - start
        return summary


@contextlib.contextmanager
def stopped_when_full(url: str) -> Iterator[None]:
    """A run that finds no space left (for a task's output, the manifest, the lease) stops
    with :class:`StoreFull`, naming the store and the space its filesystem has free."""
    try:
        yield
    except OSError as err:
        full = disk_full(err)
        if full is None:
            raise
        raise store_full(url, full) from err


def resolve_run_gripper(config: RunConfig) -> tuple[RunConfig, HandFiles | None]:
    """``config`` with its hand's identity filled in, and the hand's files (None for the box
    model); :class:`DescriptionError` (a ``ValueError``) says what is wrong with the hand,
    including an opening narrower than the narrowest object width the config draws."""
    gripper = config.annotation.gripper
    if gripper.hand is None:
        return config, None
    location = urdf_location(gripper.hand)
    gripper, files = resolve_gripper(gripper, **config.storage.options_for(location))
    assert gripper.hand is not None and gripper.hand.opening_range is not None
    widest = gripper.hand.opening_range[1] - 2 * gripper.clearance
    mesh = config.annotation.mesh
    if mesh.rescale == "smallest_extent" and widest < mesh.width_min:
        raise DescriptionError(
            f"gripper {gripper.hand.label} opens at most {widest:.4f} m (with "
            f"gripper.clearance), narrower than mesh.width_min {mesh.width_min} m: no object "
            "could be grasped across its width"
        )
    annotation = config.annotation.model_copy(update={"gripper": gripper})
    return config.model_copy(update={"annotation": annotation}), files


def _start_ray(ray: Any, num_cpus: int | None, address: str | None, verbose: bool) -> None:
    options: dict[str, Any] = {
        "log_to_driver": verbose,
        "logging_level": logging.INFO if verbose else logging.WARNING,
    }
    target = address or os.environ.get("RAY_ADDRESS")
    if target:
        ray.init(address=target, **options)
    else:
        ray.init(num_cpus=num_cpus, include_dashboard=False, **options)


@dataclass
class _Submitter:
    """Starts an object's task: with the source's bytes (read here, then put in Ray's object
    store) or with its URL (read by the worker)."""

    ray: Any
    task: Any
    config: RunConfig
    seed: int
    url: str
    options: dict[str, Any]
    summary: RunSummary
    lease_owner: str
    hand_files: Any = None  # the gripper's HandFiles in Ray's object store, or None
    _counted: set[tuple[str, str]] = field(default_factory=set)  # a retry is not counted again

    def __call__(self, entry: CatalogueEntry, oid: str, as_bytes: bool = False) -> Any:
        source: Any = entry
        if as_bytes or entry.transport == "bytes":
            source = self.ray.put(self.read(entry))
        transport = "bytes" if source is not entry else "url"
        if (oid, transport) not in self._counted:
            self._counted.add((oid, transport))
            self.summary.transports[transport] += 1
        return self.task.remote(
            source,
            oid,
            self.config,
            self.seed,
            self.url,
            self.options,
            self.config.storage.options_for(entry.location),
            self.lease_owner,
            self.hand_files,
        )

    def read(self, entry: CatalogueEntry) -> SourceBundle:
        """The entry's bytes as this process reads them (``SourceUnavailable`` if it cannot)."""
        return read_bundle(
            entry.location, entry.source, **self.config.storage.options_for(entry.location)
        )


def _drive(
    ray, submit: _Submitter, pending, cap, summary, progress, check, cancel=True, max_retries=3
) -> None:
    """Run every pending object's task, ``cap`` at a time (see :func:`_run_tasks`); a source
    that a worker cannot read past its retries, but the driver can, is sent again as bytes."""
    tally = summary.objects

    def start(job: tuple[CatalogueEntry, str, bool]) -> Any:
        entry, oid, as_bytes = job
        return submit(entry, oid, as_bytes)

    def retry(job: tuple[CatalogueEntry, str, bool], err: Exception) -> Any:
        entry, oid, as_bytes = job
        if not isinstance(err, SourceUnavailable):
            return None
        if not as_bytes and _driver_sees_content_verdict(submit, entry):
            return (entry, oid, True)  # the worker commits what its content says
        log.warning("%s: a worker cannot read %s: %s", oid, entry.source, err)
        return f"a worker cannot read the source: {_first(err)}"

    jobs = [(entry, oid, False) for entry, oid in pending]
    _run_tasks(ray, jobs, start, retry, cap, tally, check, cancel, progress, "obj", max_retries)


@dataclass(frozen=True)
class _ScenePhase:
    """What the scene phase of a run works with: Ray and the scene task made remote, the
    store (opened, and at ``url`` with ``options`` for the tasks), the run's config and seed,
    ``cap`` tasks at a time, the summary it counts into, the lease it checks, the gripper's
    files in Ray's object store (or None), and how the tasks are run (progress bar,
    cancelled on a stop, retries)."""

    ray: Any
    task: Any
    store: Any
    config: RunConfig
    seed: int
    url: str
    options: dict[str, Any]
    cap: int
    summary: RunSummary
    lease: Any
    progress: bool = True
    cancel: bool = True
    hand_files: Any = None
    max_retries: int = 3


def _run_scenes(phase: _ScenePhase) -> None:
    """Submit every clutter scene not yet committed, over the ids of the annotated objects,
    once every object is committed (so that the draws never depend on which tasks failed)."""
    summary, config = phase.summary, phase.config
    commits = read_commits(phase.store)
    if summary.objects.errors:
        summary.scenes_waiting = (
            f"{len(summary.objects.errors)} objects are not committed: scenes wait for --resume"
        )
        return
    object_ids = sorted(c.id for c in commits if c.kind == "object" and c.status == "ok")
    if not object_ids:
        summary.scenes_waiting = "no object was annotated: no scene can be composed"
        return
    done = {c.id for c in commits if c.kind == "scene"}
    wanted = [scene_id(i) for i in range(config.scenes.count)]
    pending = [sid for sid in wanted if sid not in done]
    summary.scenes.skipped = len(wanted) - len(pending)

    def start(sid: str) -> Any:
        return phase.task.remote(
            sid,
            object_ids,
            config,
            phase.seed,
            phase.url,
            phase.options,
            phase.lease.owner,
            phase.hand_files,
        )

    _run_tasks(
        phase.ray,
        pending,
        start,
        None,
        phase.cap,
        summary.scenes,
        phase.lease.check,
        phase.cancel,
        phase.progress,
        "scene",
        phase.max_retries,
    )


def _run_tasks(
    ray, jobs, start, retry, cap, tally, check, cancel, progress, unit, max_retries=3
) -> None:
    """Run every job's task, ``cap`` at a time, counting each commit in ``tally``, with a
    progress bar of ``unit``s. ``check()`` (the lease's) before each wait stops the run, its
    tasks cancelled (``cancel``), once another run may write the store. A task whose attempt
    ended for a cause of :func:`retry_cause` is run again, up to ``max_retries`` times, and
    counted in ``tally.retried``; past them, ``retry(job, err)`` (optional) turns its error
    into a job to run instead, a sentence for the error, or None (the error as it is). A job
    is a task's id or a tuple whose second item is."""
    from tqdm import tqdm

    from gpnet_datagen.datagen.retry_causes import retry_cause

    bar = tqdm(total=len(jobs), unit=unit, disable=not progress, dynamic_ncols=True)
    queue = list(jobs)
    running: dict[Any, Any] = {}
    retries: dict[Any, int] = {}  # by job: a source sent again as bytes has retries anew

    def name(job: Any) -> str:
        return job[1] if isinstance(job, tuple) else job

    def launch(job: Any) -> None:
        try:
            running[start(job)] = job
        except SourceUnavailable as err:
            tally.errors.append((name(job), f"the driver cannot read the source: {err}"))
            bar.update(1)

    with _cancelled_on_interrupt(ray, running, cancel):
        while queue or running:
            check()
            while queue and len(running) < cap:
                launch(queue.pop(0))
            if not running:
                continue
            ready, _ = ray.wait(list(running), num_returns=1, timeout=5.0)
            for ref in ready:
                job = running.pop(ref)
                try:
                    result = ray.get(ref)  # a Commit, or an object task's TaskResult
                except Exception as err:  # the task raised, or its node or worker died
                    _raise_if_interrupted(err)
                    if (full := disk_full(err)) is not None:
                        raise full from err  # no later task could write either: the run stops
                    cause, key = retry_cause(err), job[1:] if isinstance(job, tuple) else job
                    if cause is not None and retries.get(key, 0) < max_retries:
                        retries[key] = retries.get(key, 0) + 1
                        ids = tally.retried.setdefault(cause, [])
                        if name(job) not in ids:
                            ids.append(name(job))
                        log.warning("%s: retried, %s: %s", name(job), cause, _first(err))
                        launch(job)
                        continue
                    instead = retry(job, err) if retry is not None else None
                    if isinstance(instead, tuple):
                        launch(instead)
                        continue
                    tally.errors.append(
                        (name(job), instead or f"{type(err).__name__}: {_first(err)}")
                    )
                    if instead is None:
                        log.warning("%s: task failed: %s", name(job), err)
                else:
                    tally.count(_counted_cache(result, tally))
                bar.update(1)
                bar.set_postfix(
                    ok=tally.ok,
                    failed=tally.failed + len(tally.errors),
                    views=tally.views,
                    rows=tally.label_rows,
                    refresh=False,
                )
    bar.close()


def _counted_cache(result: Any, tally: Tally) -> Commit:
    """The commit of a task's ``result``, its use of the collision cache (an object task's
    :class:`TaskResult`) counted in ``tally``."""
    from gpnet_datagen.datagen.task import TaskResult

    if isinstance(result, TaskResult):
        tally.collision_cache.add(result.cache)
        return result.commit
    return result


def _raise_if_interrupted(err: Exception) -> None:
    """A task that a Ctrl-C stopped (one that took the interrupt before it could ignore it)
    is the run's interrupt, not an error of the object: KeyboardInterrupt, so that the run
    stops as interrupted (status 130)."""
    from ray.exceptions import TaskCancelledError

    if isinstance(err, TaskCancelledError) or isinstance(
        getattr(err, "cause", None), KeyboardInterrupt
    ):
        raise KeyboardInterrupt from err


@contextlib.contextmanager
def _cancelled_on_interrupt(
    ray: Any, running: dict[Any, Any], cancel: bool = True
) -> Iterator[None]:
    """On Ctrl-C, once the run has lost its lease, or once the store is full (an
    ``OSError``), the tasks still running are stopped
    before the run stops: a stopped run stops now, not once the work handed out is done. What
    they had written is not committed, and ``--resume`` redoes it.

    On a cluster they are cancelled (their workers killed). With ``cancel`` off (the local
    Ray this run started, which its shutdown stops whole) they are not: a task that finishes
    while Ray force-cancels it can crash the driver's Ray core (its check "tried to complete
    task that was not pending", Ray 2.61), which ends the run with status 1, not 130."""
    from gpnet_datagen.datagen.lease import LeaseHeld

    try:
        yield
    except (KeyboardInterrupt, LeaseHeld, OSError):
        for ref in list(running) if cancel else []:
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
        raise


def _driver_sees_content_verdict(submit: _Submitter, entry: CatalogueEntry) -> bool:
    """Whether the driver, reading the source itself, finds a file of it missing too: only
    then is "missing" a verdict on the source rather than on a worker's reach."""
    try:
        return not submit.read(entry).complete()
    except SourceUnavailable:
        return False


def _first(err: Exception) -> str:
    text = str(getattr(err, "cause", None) or err)
    return text.strip().splitlines()[-1] if text.strip() else type(err).__name__
