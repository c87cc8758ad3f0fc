"""The Ray driver: one task per object, a bounded number in flight, resumable."""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gpnet_datagen.schemas.config import RunConfig
from gpnet_datagen.schemas.manifest import ObjectCommit
from gpnet_datagen.storage.reader import read_commits
from gpnet_datagen.storage.store import open_store
from gpnet_datagen.storage.writer import StoreError, create_store, read_manifest

log = logging.getLogger(__name__)


@dataclass
class RunSummary:
    """What a run did; ``errors`` lists objects whose task failed for another reason than
    their mesh (they are not committed, so ``--resume`` tries them again)."""

    url: str
    skipped: int = 0
    ok: int = 0
    failed: int = 0
    views: int = 0
    label_rows: int = 0
    positive_rows: int = 0
    seconds: float = 0.0
    failures: list[tuple[str, str]] = field(default_factory=list)
    errors: list[tuple[str, str]] = field(default_factory=list)


def check_output(url: str, resume: bool) -> None:
    """Refuse an output that is a file, or that holds a run while ``resume`` is not set
    (reads only: nothing is written before the lease is held)."""
    path = Path(url) if "://" not in url else None
    if path is not None and path.exists() and not path.is_dir():
        raise StoreError(f"{url} exists and is a file, not a store")
    if path is not None and not path.exists():
        return
    existing = read_manifest(open_store(url))
    if existing is not None and not resume:
        raise StoreError(f"{url} already holds a run; pass --resume to finish it")


def run(
    sources: list[Path],
    ids: list[str],
    config: RunConfig,
    seed: int,
    url: str,
    *,
    resume: bool = False,
    num_cpus: int | None = None,
    address: str | None = None,
    progress: bool = True,
    max_retries: int = 3,
    max_calls: int = 25,
    verbose: bool = False,
) -> RunSummary:
    """Annotate, render and write every source not yet committed in the store at ``url``.

    A task whose worker dies is retried ``max_retries`` times; worker processes are replaced
    after ``max_calls`` objects."""
    import ray

    from gpnet_datagen.datagen.lease import Lease
    from gpnet_datagen.datagen.task import process_object

    start = time.perf_counter()
    check_output(url, resume)
    lease = Lease(open_store(url))
    lease.acquire(keep_alive=True)  # before anything is written to the store
    summary = RunSummary(url=url)
    try:
        store = create_store(url, config, seed)
        done = {c.object_id for c in read_commits(store)}
        pending = [(s, i) for s, i in zip(sources, ids, strict=True) if i not in done]
        summary.skipped = len(sources) - len(pending)
        if not pending:
            return summary
        _start_ray(ray, num_cpus, address, verbose)
        try:
            # a fresh worker process every ``max_calls`` objects bounds what pybullet, trimesh
            # and embree may keep between objects
            task = ray.remote(max_retries=max_retries, retry_exceptions=False, max_calls=max_calls)(
                process_object
            )
            in_flight_cap = max(2, 2 * int(ray.cluster_resources().get("CPU", 1)))
            _drive(ray, task, pending, config, seed, url, in_flight_cap, summary, progress)
        finally:
            if address is None and not os.environ.get("RAY_ADDRESS"):
                ray.shutdown()
    finally:
        lease.release()
        summary.seconds = time.perf_counter() - start
    return summary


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


def _drive(ray, task, pending, config, seed, url, cap, summary, progress) -> None:
    from tqdm import tqdm

    bar = tqdm(total=len(pending), unit="obj", disable=not progress, dynamic_ncols=True)
    queue = list(pending)
    running: dict[Any, str] = {}
    while queue or running:
        while queue and len(running) < cap:
            source, oid = queue.pop(0)
            running[task.remote(str(source), oid, config, seed, url)] = oid
        ready, _ = ray.wait(list(running), num_returns=1, timeout=5.0)
        for ref in ready:
            oid = running.pop(ref)
            try:
                commit: ObjectCommit = ray.get(ref)
            except Exception as err:  # the task raised, or its worker died past its retries
                summary.errors.append((oid, f"{type(err).__name__}: {err}".splitlines()[0]))
                log.warning("%s: task failed: %s", oid, err)
            else:
                _count(summary, commit)
            bar.update(1)
            bar.set_postfix(
                ok=summary.ok,
                failed=summary.failed + len(summary.errors),
                views=summary.views,
                rows=summary.label_rows,
                refresh=False,
            )
    bar.close()


def _count(summary: RunSummary, commit: ObjectCommit) -> None:
    if commit.status == "ok":
        summary.ok += 1
        summary.views += commit.views
        summary.label_rows += commit.label_rows
        summary.positive_rows += commit.positive_rows
    else:
        summary.failed += 1
        summary.failures.append((commit.object_id, commit.reason))
