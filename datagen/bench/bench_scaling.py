"""What ``datagen bench`` measures of Ray workers: the wall seconds of the same objects on
one worker of one CPU and on two workers of one CPU each, and the resident memory of each
worker; on one node (:func:`scaling`) and on a cluster of two nodes on this machine's
loopback (:func:`cluster_scaling`, :class:`LoopbackCluster`)."""

from __future__ import annotations

import os
import resource
import shutil
import signal
import socket
import subprocess
import sys
import sysconfig
import tempfile
import threading
import time
from collections.abc import Callable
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
                team = [actor.remote(cores[i] if pinned else None) for i in range(workers)]
                run = _timed_run(team, bundles, paths, config, folder / f"scale{workers}.zarr")
                seconds.append(run[0])
                worker_mb.append(run[1])
                peaks.append(worker_peaks_mb() or 0.0)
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


def _timed_run(
    team: list[Any], bundles: list[Any], paths: list[Path], config: RunConfig, store: Path
) -> tuple[float, list[float]]:
    """The wall seconds of ``paths`` (their ``bundles``) on the actors of ``team``, each object
    to whichever is free (a warm-up object each first, at once, before the clock), and each
    actor's peak RSS (MB) after; the actors are killed."""
    import ray

    url = str(store)
    create_store(url, config, 0)
    ray.get([w.run.remote(bundles[0], f"w{i}", config, url) for i, w in enumerate(team)])
    start = time.perf_counter()
    items = [(b, p.parent.name) for b, p in zip(bundles, paths, strict=True)]
    _each_to_a_free_worker(team, items, config, url)
    seconds = time.perf_counter() - start
    peaks = ray.get([w.peak_mb.remote() for w in team])
    for w in team:
        ray.kill(w)
    return seconds, peaks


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
    """The largest peak RSS (MB, Linux's VmHWM) of this process's Ray worker processes
    (``ray::...`` below it: a local ``ray.init`` starts the raylet, which starts them), 0
    where none is; None where /proc does not give it. Another user's Ray workers on a
    shared machine are not counted."""
    proc = Path("/proc")
    if not (proc / "self" / "status").is_file():
        return None
    peak = 0.0
    for pid in _descendants(os.getpid()):
        entry = proc / str(pid)
        try:
            if not (entry / "cmdline").read_bytes().startswith(b"ray::"):
                continue
            for line in (entry / "status").read_text().splitlines():
                if line.startswith("VmHWM:"):
                    peak = max(peak, int(line.split()[1]) / 1024)
        except OSError:  # the process exited meanwhile
            continue
    return peak


def _parents() -> dict[int, int]:
    """Every process's parent, by process id (Linux's /proc; empty elsewhere)."""
    out: dict[int, int] = {}
    proc = Path("/proc")
    if not proc.is_dir():
        return out
    for entry in proc.iterdir():
        if entry.name.isdigit():
            try:
                out[int(entry.name)] = int(
                    (entry / "stat").read_text().rsplit(")", 1)[1].split()[1]
                )
            except (OSError, ValueError, IndexError):  # it exited meanwhile
                continue
    return out


def _descendants(pid: int) -> set[int]:
    """The ids of every process below ``pid``."""
    children: dict[int, list[int]] = {}
    for child, parent in _parents().items():
        children.setdefault(parent, []).append(child)
    found: set[int] = set()
    stack = [pid]
    while stack:
        for child in children.get(stack.pop(), []):
            if child not in found:
                found.add(child)
                stack.append(child)
    return found


def _peak_rss_after(bundle: Any, object_id: str, config: RunConfig, url: str) -> float:
    """Run one object in this worker; the worker's peak RSS (MB) since it started."""
    from gpnet_datagen.datagen.task import process_object

    process_object(bundle, object_id, config, 0, url)
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


HEAD_IP, NODE_IP = "127.0.0.2", "127.0.0.3"  # loopback addresses: nothing leaves the machine


@dataclass(frozen=True)
class ClusterScaling:
    """The objects of :func:`scaling` on a two-node loopback cluster: ``one_s`` one worker of
    one CPU on the head node, ``two_s`` two of one CPU each, one a node (wall seconds, the
    same exclusions as :class:`Scaling`); each worker's peak RSS (MB), by node address;
    ``start_s`` the seconds both nodes took to start (not in either figure)."""

    one_s: float
    two_s: float
    one_worker_mb: float
    two_workers_mb: dict[str, float]
    start_s: float
    pinned: bool

    @property
    def efficiency(self) -> float:
        """(one_s / two_s) / 2, as :attr:`Scaling.efficiency`."""
        return (self.one_s / self.two_s) / 2


class LoopbackCluster:
    """A Ray cluster of two nodes on this machine: a head on 127.0.0.2 and a worker node on
    127.0.0.3 (``ray start``, ``cpus`` each, no dashboard, ports of their own), with token
    authentication on: ``ray get-auth-token --generate`` makes the one token of this user
    (``~/.ray/auth_token``) where there is none, and both nodes and the driver use it.

    Each node gets a temp folder of its own, which names every process of that node (GCS,
    raylet, the dashboard and runtime-env agents, the workers); leaving the ``with`` block,
    on an error too, stops each of them and each of their descendants by its id (SIGKILL:
    ``ray stop`` would stop other users' Ray on the machine as well) and removes the folders.
    ``address`` is the head's ``ip:port``; ``start_s`` the seconds the nodes took to start."""

    def __init__(self, cpus: int = 1) -> None:
        self.cpus = cpus
        self.port = _free_port()
        self.address = f"{HEAD_IP}:{self.port}"
        self.start_s = 0.0
        self._temps: list[str] = []
        self.env = os.environ | {
            "RAY_USAGE_STATS_ENABLED": "0",
            "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "1",  # several nodes, on any system
        }

    def __enter__(self) -> LoopbackCluster:
        start = time.perf_counter()
        ray = _script("ray")
        try:
            subprocess.run(
                [ray, "get-auth-token", "--generate"], env=self.env, check=True, capture_output=True
            )
            self._start(
                [ray, "start", "--head", f"--port={self.port}", "--include-dashboard=false"]
                + [f"--ray-client-server-port={_free_port()}", f"--dashboard-port={_free_port()}"],
                HEAD_IP,
            )
            self._start([ray, "start", f"--address={self.address}"], NODE_IP)
        except BaseException:
            self.stop()
            raise
        self.start_s = time.perf_counter() - start
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _start(self, command: list[str], ip: str) -> None:
        temp = tempfile.mkdtemp(prefix="rayb-", dir="/tmp")  # short: it holds unix sockets
        self._temps.append(temp)
        command += [f"--node-ip-address={ip}", f"--num-cpus={self.cpus}", f"--temp-dir={temp}"]
        for attempt in (1, 2):
            done = subprocess.run(
                [*command, "--disable-usage-stats"],
                env=self.env,
                capture_output=True,
                text=True,
                timeout=180,
            )
            if done.returncode == 0 or attempt == 2:
                break
            if "timed out during startup" not in done.stdout + done.stderr:
                break
            # Ray waits a fixed 30 s for a node to register, which a busy machine can pass:
            # the node's processes are stopped and it is started once more
            kill_all(processes_naming([temp]))
        if done.returncode != 0:
            tail = " ".join((done.stdout + done.stderr).split()[-40:])
            raise RuntimeError(f"ray start of the node at {ip} failed: {tail}")

    def processes(self) -> list[int]:
        """The ids of every process of the cluster: those whose command line names a node's
        temp folder or the head's port, and their descendants."""
        markers = [*self._temps, f":{self.port} "]
        return processes_naming(markers)

    def stop(self) -> None:
        """Stop every process of the cluster by its id (twice: one may start another while
        the first are stopped), then remove the nodes' folders."""
        for _ in range(2):
            kill_all(self.processes())
            time.sleep(0.3)
        for temp in self._temps:
            shutil.rmtree(temp, ignore_errors=True)


def kill_all(pids: list[int]) -> None:
    """SIGKILL each of ``pids`` that is still there (the tests' helper too)."""
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def processes_naming(markers: list[str]) -> list[int]:
    """The ids of the processes whose command line holds any of ``markers`` (this one's
    excepted), and of all their descendants (Linux's /proc; none elsewhere)."""
    parents: dict[int, int] = {}
    matched: set[int] = set()
    proc = Path("/proc")
    if not proc.is_dir():
        return []
    for entry in proc.iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="ignore")
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):  # it exited meanwhile
            continue
        pid = int(entry.name)
        parents[pid] = ppid
        if pid != os.getpid() and any(m in cmdline + " " for m in markers):
            matched.add(pid)
    grown = True
    while grown:
        extra = {pid for pid, ppid in parents.items() if ppid in matched and pid not in matched}
        matched |= extra
        grown = bool(extra)
    return sorted(matched)


def cluster_scaling(
    paths: list[Path], config: RunConfig, folder: Path, connect: Callable[[str], None] | None = None
) -> ClusterScaling:
    """:func:`scaling`'s comparison on a :class:`LoopbackCluster` (one CPU a node): one worker
    on the head node, then two, one on each node, each an actor held to a core of its own
    where the system allows it (the head's worker the first core, the other node's the
    second), objects to whichever is free, the sources sent by the driver as bytes and the
    store a local folder both nodes see. The cluster is stopped, by process id, before this
    returns or raises. ``connect`` (the address in) replaces ``ray.init`` of the driver."""
    import ray

    from gpnet_datagen.workers.mesh.mesh_io import read_bundle

    bundles = [read_bundle(str(p), str(p)) for p in paths]
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    pinned = len(cores) >= 2
    seconds: list[float] = []
    worker_mb: list[list[float]] = []
    with LoopbackCluster(cpus=1) as cluster:
        if connect is None:
            ray.init(address=cluster.address, log_to_driver=False)
        else:
            connect(cluster.address)
        try:
            actor = ray.remote(num_cpus=1)(_PinnedWorker)
            nodes = (HEAD_IP, NODE_IP)
            for workers in (1, 2):
                team = [
                    actor.options(resources={f"node:{nodes[i]}": 0.001}).remote(
                        cores[i] if pinned else None
                    )
                    for i in range(workers)
                ]
                run = _timed_run(team, bundles, paths, config, folder / f"cluster{workers}.zarr")
                seconds.append(run[0])
                worker_mb.append(run[1])
        finally:
            ray.shutdown()
    return ClusterScaling(
        one_s=seconds[0],
        two_s=seconds[1],
        one_worker_mb=worker_mb[0][0],
        two_workers_mb=dict(zip((HEAD_IP, NODE_IP), worker_mb[1], strict=True)),
        start_s=cluster.start_s,
        pinned=pinned,
    )


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _script(name: str) -> str:
    """The console script ``name`` beside this interpreter (a virtual environment run
    without being activated has none on PATH), else the one on PATH."""
    path = Path(sysconfig.get_path("scripts")) / name
    if path.exists():
        return str(path)
    found = shutil.which(name) or str(Path(sys.executable).parent / name)
    return found
