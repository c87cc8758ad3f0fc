"""What ``datagen bench`` measures of Ray workers: the wall seconds of the same objects on
1 and 2 workers, and the largest resident memory of a worker."""

from __future__ import annotations

import resource
import subprocess
import threading
import time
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


def scaling(
    paths: list[Path], config: RunConfig, folder: Path, heavy: list[Path], paper: RunConfig
) -> tuple[float, float, float]:
    """Wall seconds of the same objects on 1 and 2 Ray workers of one 2-CPU instance (Ray
    start-up excluded; one worker: each task takes both CPUs, so they run one at a time), and the
    largest RSS (MB) of a worker: its own peak once it has run one of the ``heavy`` objects at
    the ``paper`` config (after the timed runs, on the 2-worker cluster), or any worker's peak
    in the timed runs if larger. On Linux each worker's peak is read from /proc before the
    cluster stops, so nothing runs beside the timed work (a ``ps`` every 0.2 s took about 3 %
    of a core, from the 2-worker run's cores alone); elsewhere ``ps`` is sampled."""
    import ray

    from gpnet_datagen.datagen.task import process_object
    from gpnet_datagen.workers.mesh_io import read_bundle

    bundles = [read_bundle(str(p), str(p)) for p in paths]
    sampler = WorkerMemory()
    linux = worker_peaks_mb() is not None
    if not linux:
        sampler.start()
    seconds, peaks = [], [0.0]
    try:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        try:
            # one Ray instance for both: a task that takes both CPUs runs alone (one worker at
            # a time), one that takes one CPU runs beside another (two workers)
            for cpus in (1, 2):
                url = str(folder / f"scale{cpus}.zarr")
                create_store(url, config, 0)
                task = ray.remote(num_cpus=2 // cpus)(process_object)
                # start every worker before the clock: one warm-up object per worker at once
                ray.get(
                    [task.remote(bundles[0], f"warmup{i}", config, 0, url) for i in range(cpus)]
                )
                start = time.perf_counter()
                ray.get(
                    [
                        task.remote(b, p.parent.name, config, 0, url)
                        for b, p in zip(bundles, paths, strict=True)
                    ]
                )
                seconds.append(time.perf_counter() - start)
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
    return seconds[0], seconds[1], max(max(peaks), sampler.peak_mb)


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
