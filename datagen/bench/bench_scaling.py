"""What ``datagen bench`` measures of Ray workers: the wall seconds of the same objects on
one worker of one CPU and on two workers of one CPU each, and the resident memory of each
worker."""

from __future__ import annotations

import resource
import subprocess
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gpnet_datagen.schemas.config import RunConfig
from gpnet_datagen.storage.writer import create_store


class WorkerMemory:
    """The largest RSS (MB) of any Ray worker process (``ray::...``), sampled every 0.2 s
    in a thread between :meth:`start` and :meth:`stop`."""

    def __init__(self) -> None:
        self.peak_mb = 0.0
        self._done = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._done.clear()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._done.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None

    def _sample(self) -> None:
        while not self._done.is_set():
            out = subprocess.run(["ps", "-eo", "rss,args"], capture_output=True, text=True).stdout
            for line in out.splitlines()[1:]:
                rss, _, args = line.strip().partition(" ")
                if args.startswith("ray::"):
                    self.peak_mb = max(self.peak_mb, int(rss) / 1024)
            time.sleep(0.2)


@dataclass(frozen=True)
class Scaling:
    """The same objects on one Ray worker with one CPU and on two with one CPU each.

    ``one_s``, ``two_s``: wall seconds (start-up and a warm-up object per worker excluded);
    ``one_worker_mb``: the one worker's peak RSS (MB) after its run; ``two_workers_mb``: each
    of the two workers' peak RSS; ``paper_peak_mb``: the largest peak RSS of a worker that
    has run one of the heavy objects at the paper config (or of any worker, where larger)."""

    one_s: float
    two_s: float
    one_worker_mb: float
    two_workers_mb: tuple[float, ...]
    paper_peak_mb: float
    pinned: bool  # whether each worker was held to its one core (Linux), not only counted

    @property
    def efficiency(self) -> float:
        """(one_s / two_s) / 2: 1.0 where two workers halve the wall time."""
        return (self.one_s / self.two_s) / 2


class _PinnedWorker:
    """A Ray actor held to one core (Linux: its process's CPU affinity, every thread of it,
    so a library's own threads cannot borrow the other core) that processes objects."""

    def __init__(self, core: int | None) -> None:
        import os

        if core is not None and hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, {core})

    def run(self, bundle: Any, object_id: str, config: RunConfig, url: str) -> None:
        from gpnet_datagen.datagen.task import process_object

        process_object(bundle, object_id, config, 0, url)

    def peak_mb(self) -> float:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def scaling(
    paths: list[Path], config: RunConfig, folder: Path, heavy: list[Path], paper: RunConfig
) -> Scaling:
    """Wall seconds of the same objects on one Ray worker of one CPU, then on two workers of
    one CPU each (Ray start-up and one warm-up object per worker excluded), each worker an
    actor held to a core of its own where the system allows it (one worker: the first core;
    two: the first two), objects handed to whichever worker is free; each worker's peak RSS
    after its run, and the largest RSS (MB) of a worker once it has run one of the ``heavy``
    objects at the ``paper`` config (after the timed runs, on two workers), or any worker's
    peak in the timed runs if larger. On Linux each worker's peak is read from /proc before
    the cluster stops, so nothing runs beside the timed work; elsewhere ``ps`` is sampled."""
    import os

    import ray

    from gpnet_datagen.workers.mesh.mesh_io import read_bundle

    bundles = [read_bundle(str(p), str(p)) for p in paths]
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    pinned = len(cores) >= 2
    sampler = WorkerMemory()
    linux = worker_peaks_mb() is not None
    if not linux:
        sampler.start()
    seconds: list[float] = []
    worker_mb: list[list[float]] = []
    peaks = [0.0]
    try:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        try:
            actor = ray.remote(num_cpus=1)(_PinnedWorker)
            for workers in (1, 2):
                url = str(folder / f"scale{workers}.zarr")
                create_store(url, config, 0)
                team = [actor.remote(cores[i] if pinned else None) for i in range(workers)]
                # start every worker before the clock: one warm-up object each, at once
                warm = [w.run.remote(bundles[0], f"w{i}", config, url) for i, w in enumerate(team)]
                ray.get(warm)
                start = time.perf_counter()
                _each_to_a_free_worker(
                    team,
                    [(b, p.parent.name) for b, p in zip(bundles, paths, strict=True)],
                    config,
                    url,
                )
                seconds.append(time.perf_counter() - start)
                worker_mb.append(ray.get([w.peak_mb.remote() for w in team]))
                peaks.append(worker_peaks_mb() or 0.0)
                for w in team:
                    ray.kill(w)
            # each worker's own peak, after a paper object
            url = str(folder / "memory.zarr")
            create_store(url, paper, 0)
            measured = ray.remote(_peak_rss_after)
            peaks += ray.get(
                [
                    measured.remote(read_bundle(str(p), str(p)), p.parent.name, paper, url)
                    for p in heavy
                ]
            )
            peaks.append(worker_peaks_mb() or 0.0)
        finally:
            ray.shutdown()
    finally:
        if not linux:
            sampler.stop()
    return Scaling(
        one_s=seconds[0],
        two_s=seconds[1],
        one_worker_mb=worker_mb[0][0],
        two_workers_mb=tuple(worker_mb[1]),
        paper_peak_mb=max(max(peaks), sampler.peak_mb),
        pinned=pinned,
    )


def _each_to_a_free_worker(
    team: list[Any], items: list[tuple[Any, str]], config: RunConfig, url: str
) -> None:
    """Run every (bundle, object id) of ``items``, each on whichever worker of ``team`` is
    free first, in order."""
    import ray

    queue = list(items)
    pending: dict[Any, Any] = {}
    for worker in team:
        if queue:
            bundle, oid = queue.pop(0)
            pending[worker.run.remote(bundle, oid, config, url)] = worker
    while pending:
        (done,), _ = ray.wait(list(pending), num_returns=1)
        worker = pending.pop(done)
        ray.get(done)
        if queue:
            bundle, oid = queue.pop(0)
            pending[worker.run.remote(bundle, oid, config, url)] = worker


def worker_peaks_mb() -> float | None:
    """The largest peak RSS (MB, Linux's VmHWM) of the Ray worker processes (``ray::...``)
    running now, 0 where none is; None where /proc does not give it."""
    proc = Path("/proc")
    if not (proc / "self" / "status").is_file():
        return None
    peak = 0.0
    for entry in proc.iterdir():
        if not entry.name.isdigit():
            continue
        try:
            if not (entry / "cmdline").read_bytes().startswith(b"ray::"):
                continue
            for line in (entry / "status").read_text().splitlines():
                if line.startswith("VmHWM:"):
                    peak = max(peak, int(line.split()[1]) / 1024)
        except OSError:  # the process exited meanwhile
            continue
    return peak


def _peak_rss_after(bundle: Any, object_id: str, config: RunConfig, url: str) -> float:
    """Run one object in this worker; the worker's peak RSS (MB) since it started."""
    from gpnet_datagen.datagen.task import process_object

    process_object(bundle, object_id, config, 0, url)
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
