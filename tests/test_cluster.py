"""The cluster data flow: a head with no CPUs where the driver runs, and a worker node that
cannot see the driver's catalogue folder (its own mount namespace, a tmpfs over the folder),
writing to an S3 store on a moto server on loopback. Nothing may be lost on such a node."""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest

from conftest import (
    CATALOGUE,
    descendants,
    free_port,
    installed_script,
    kill_all,
    moto_s3,
    processes_under,
)
from gpnet_datagen.storage.checks.validate import validate_store
from gpnet_datagen.storage.info import store_info
from gpnet_datagen.storage.reader import open_dataset

CONFIG = """\
annotation: {sampling: {target_grasps: 20}, stable_poses: {max_poses: 2}}
cameras: {views_per_pose: 2}
"""
AWS = {
    "AWS_ACCESS_KEY_ID": "test",
    "AWS_SECRET_ACCESS_KEY": "test",
    "AWS_DEFAULT_REGION": "us-east-1",
}


def environment(cluster: bool = False) -> dict[str, str]:
    """The processes' environment: the S3 credentials (never on a command line), and multi-node
    Ray allowed for the cluster's processes only (a single local node stays pinned to
    127.0.0.1, see conftest)."""
    multi = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "1" if cluster else "0"}
    return os.environ | AWS | multi | {"RAY_USAGE_STATS_ENABLED": "0", "PYTHONUNBUFFERED": "1"}


@pytest.fixture(scope="module")
def s3():
    """A moto S3 server on loopback with a bucket ``cluster``; yields its endpoint. (moto
    keeps buckets per process, so the name differs from the other S3 tests'.)"""
    with moto_s3(AWS, "cluster") as endpoint:
        yield endpoint


def filesystem(endpoint: str):
    import s3fs

    return s3fs.S3FileSystem(key="test", secret="test", client_kwargs={"endpoint_url": endpoint})


@pytest.fixture(scope="module")
def catalogue(tmp_path_factory) -> Path:
    """Three catalogue objects (one whose mesh has NaN vertices) and a file that is no mesh."""
    folder = tmp_path_factory.mktemp("cluster") / "meshes"
    for index in ("001", "003", "168"):
        shutil.copytree(CATALOGUE / index, folder / index)
    (folder / "README.txt").write_text("not a mesh")
    return folder


@pytest.fixture(scope="module")
def config_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("config") / "small.yaml"
    path.write_text(CONFIG)
    return path


HEAD = "127.0.0.2"


class Nodes:
    """The nodes of one Ray cluster, started with ``ray start`` on loopback addresses, its
    head on 127.0.0.2. Each node has a temp folder of its own (short: it holds unix sockets),
    which names every process of that node; :meth:`stop` stops every process of every node
    by its id."""

    def __init__(self) -> None:
        self.env = environment(cluster=True)
        subprocess.run(
            [installed_script("ray"), "get-auth-token", "--generate"],
            env=self.env,
            check=True,
            capture_output=True,
        )
        self.port = free_port()
        self.address = f"{HEAD}:{self.port}"
        self.temps: dict[str, str] = {}  # node address -> its temp folder

    def command(self, ip: str, cpus: int) -> list[str]:
        """``ray start`` of the node at ``ip`` with ``cpus`` CPUs: the head at :data:`HEAD`,
        else a worker node of this cluster."""
        self.temps[ip] = tempfile.mkdtemp(prefix="rayn-", dir="/tmp")
        common = [f"--node-ip-address={ip}", f"--num-cpus={cpus}", f"--temp-dir={self.temps[ip]}"]
        common += ["--disable-usage-stats"]
        if ip != HEAD:
            return [installed_script("ray"), "start", f"--address={self.address}", *common]
        return [installed_script("ray"), "start", "--head", f"--port={self.port}", *common] + [
            "--include-dashboard=false",
            f"--ray-client-server-port={free_port()}",
            f"--dashboard-port={free_port()}",
        ]

    def start(self, *commands: list[str], extra: dict[str, str] | None = None) -> None:
        """Run ``commands`` (node starts) one after another, with ``extra`` in their
        environment (what the nodes' workers inherit); each must succeed. A node that Ray
        gives up on before it registered (a fixed 30 s, which a busy 2-core machine can pass)
        has its processes stopped and is started once more."""
        for command in commands:
            for attempt in (1, 2):
                done = subprocess.run(
                    command,
                    env=self.env | (extra or {}),
                    stdout=subprocess.PIPE,
                    stderr=subprocess.STDOUT,
                    text=True,
                    timeout=180,
                )
                given_up = "timed out during startup" in done.stdout
                if done.returncode == 0 or attempt == 2 or not given_up:
                    break
                kill_all([pid for temp in self._temps_in(command) for pid in processes_under(temp)])
            assert done.returncode == 0, done.stdout

    def _temps_in(self, command: list[str]) -> list[str]:
        """The node temp folders that ``command`` names."""
        return [temp for temp in self.temps.values() if any(temp in part for part in command)]

    def processes(self, ip: str | None = None) -> list[int]:
        """The processes of the node at ``ip``, or of every node (and any that names the
        cluster's address)."""
        markers = [self.temps[ip]] if ip else [*self.temps.values(), f":{self.port} "]
        return sorted({pid for marker in markers for pid in processes_under(marker)})

    def stop(self) -> None:
        kill_all(self.processes())
        time.sleep(0.5)
        left = self.processes()
        for temp in self.temps.values():
            shutil.rmtree(temp, ignore_errors=True)
        assert not left, f"Ray processes left behind: {left}"


@pytest.fixture(scope="module")
def two_nodes(catalogue):
    """A head on 127.0.0.2 with no CPUs and a worker node on 127.0.0.3 with 2 CPUs that sees
    an empty tmpfs where the catalogue is; yields the cluster's address. Every process of
    both nodes is stopped by its id at the end."""
    if os.geteuid() != 0:
        pytest.fail("the cluster test mounts a tmpfs in its own namespace: run it as root")
    nodes = Nodes()
    try:
        nodes.start(nodes.command(HEAD, 0))
        hidden = f'mount -t tmpfs tmpfs {catalogue} && test -z "$(ls -A {catalogue})" && exec '
        nodes.start(
            ["unshare", "-m", "sh", "-c", hidden + shlex.join(nodes.command("127.0.0.3", 2))]
        )
        yield nodes.address
    finally:
        nodes.stop()


def datagen(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """``datagen`` as a separate driver process."""
    return subprocess.run(
        [sys.executable, "-m", "gpnet_datagen.datagen.cli", *args],
        env=env or environment(),
        capture_output=True,
        text=True,
        timeout=600,
    )


class Driver:
    """``datagen`` as a separate driver process started now, in the background; :meth:`result`
    waits for it (600 s from its start, as :func:`datagen`). Its output goes to files, which a
    driver cannot fill up as it would a pipe. A local run (not ``cluster``) gets a Ray temp
    folder of its own, which names every process of its Ray instance; :meth:`stop` stops
    those left, by their ids."""

    def __init__(
        self,
        folder: Path,
        name: str,
        *args: str,
        cluster: bool = False,
        extra: dict[str, str] | None = None,
    ):
        self.stdout, self.stderr = folder / f"{name}.stdout", folder / f"{name}.stderr"
        self.ray_temp = None if cluster else tempfile.mkdtemp(prefix="rayl-", dir="/tmp")
        env = environment(cluster) | ({"RAY_TMPDIR": self.ray_temp} if self.ray_temp else {})
        self.deadline = time.monotonic() + 600
        with self.stdout.open("w") as out, self.stderr.open("w") as err:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "gpnet_datagen.datagen.cli", *args],
                env=env | (extra or {}),
                stdout=out,
                stderr=err,
            )

    def result(self) -> subprocess.CompletedProcess:
        try:
            self.process.wait(max(0.0, self.deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            self.stop()
            raise
        out, err = self.stdout.read_text(), self.stderr.read_text()
        return subprocess.CompletedProcess(self.process.args, self.process.returncode, out, err)

    def stop(self) -> None:
        """Stop the driver if it still runs, with every process below it, by their ids, listed
        first (orphans are re-parented); then any process of its Ray instance left."""
        if self.process.poll() is None:
            kill_all([*descendants(self.process.pid), self.process.pid])
        self.process.wait()
        if self.ray_temp is None:
            return
        if left := processes_under(self.ray_temp):
            kill_all(left)
            time.sleep(0.5)
        left = processes_under(self.ray_temp)
        shutil.rmtree(self.ray_temp, ignore_errors=True)
        assert not left, f"Ray processes left behind: {left}"


def stop_all(drivers) -> None:
    """Stop every driver, then say which left Ray processes behind."""
    errors = []
    for driver in drivers:
        try:
            driver.stop()
        except AssertionError as err:
            errors.append(str(err))
    assert not errors, "; ".join(errors)


# The driver runs that the tests read, started in this order before this module's first test.
# A run spends much of its time waiting on Ray (its start, its workers' imports), so the runs
# go side by side, and beside the tests that need none: the longest local chain (a failing run
# and its resume) while the cluster starts, then the cluster's runs (the longest path), then
# the single-node references.
BACKGROUND = (
    "unreachable_runs",
    "s3_cluster_run",
    "runs",
    "node_lost_run",
    "single_node_run",
    "s3_folder_run",
)


@pytest.fixture(scope="module", autouse=True)
def started_together(request):
    """Start, at once, the background runs that this module's selected tests read. One that
    cannot start (no cluster as another user than root) fails the tests that read it only."""
    wanted = {
        name
        for item in request.session.items
        if getattr(item, "module", None) is request.module
        for name in item.fixturenames
    }
    for name in BACKGROUND:
        if name in wanted:
            try:
                request.getfixturevalue(name)
            except (Exception, pytest.fail.Exception, pytest.skip.Exception):
                pass  # pytest keeps the error and raises it in each test that asks for it


def s3_options(endpoint: str) -> dict:
    return {"key": "test", "secret": "test", "client_kwargs": {"endpoint_url": endpoint}}


@pytest.fixture(scope="module")
def single_node_run(catalogue, config_file, tmp_path_factory):
    """The catalogue folder on one local node (2 CPUs) into a local store: the arrays the
    cluster's run must give, and a store that a resume with another catalogue must refuse."""
    folder = tmp_path_factory.mktemp("single-node")
    url = str(folder / "local.zarr")
    args = ["--catalogue", str(catalogue), "--config", str(config_file), "-q"]
    driver = Driver(folder, "alone", "run", *args, "--output", url, "--num-cpus", "2")
    yield driver, url
    driver.stop()


@pytest.fixture(scope="module")
def runs(two_nodes, s3, catalogue, config_file, tmp_path_factory):
    """On the cluster, the catalogue folder (which its worker node cannot see) into S3, and
    the same into a local output, which must be refused before any work."""
    folder = tmp_path_factory.mktemp("cluster-runs")
    common = ["run", "--catalogue", str(catalogue), "--config", str(config_file), "-q"]
    common += ["--address", two_nodes]
    url, refused = "s3://cluster/cluster.zarr", folder / "x.zarr"
    drivers = {
        "done": Driver(
            folder, "done", *common, "--output", url, "--endpoint-url", s3, cluster=True
        ),
        "refused": Driver(folder, "refused", *common, "--output", str(refused), cluster=True),
    }
    yield drivers, url, refused
    stop_all(drivers.values())


@pytest.fixture(scope="module")
def s3_catalogue(s3, tmp_path_factory) -> Path:
    """A catalogue on S3, ``s3://cluster/meshes/``: two URDFs with their meshes beside them, a
    loose mesh, and a URDF whose mesh is missing; returns a local copy of it."""
    fs = filesystem(s3)
    for index in ("001", "003"):
        for path in (CATALOGUE / index).iterdir():  # a URDF with its mesh beside it
            fs.put_file(str(path), f"cluster/meshes/{index}/{path.name}")
    fs.put_file(str(CATALOGUE / "005" / "005.obj"), "cluster/meshes/loose/005.obj")
    lost = '<robot name="l"><link name="l"><visual><geometry><mesh filename="gone.obj"/>'
    fs.pipe_file(
        "cluster/meshes/lost/lost.urdf", (lost + "</geometry></visual></link></robot>").encode()
    )
    folder = tmp_path_factory.mktemp("s3-copy") / "meshes"
    fs.get("cluster/meshes/", str(folder), recursive=True)
    return folder


@pytest.fixture(scope="module")
def s3_cluster_run(two_nodes, s3, s3_catalogue, config_file, tmp_path_factory):
    """The catalogue on S3, on the cluster, into S3."""
    url = "s3://cluster/from-s3.zarr"
    args = ["run", "--catalogue", "s3://cluster/meshes/", "--config", str(config_file)]
    args += ["--output", url, "--endpoint-url", s3, "--address", two_nodes, "-q"]
    driver = Driver(tmp_path_factory.mktemp("s3-cluster"), "done", *args, cluster=True)
    yield driver, url
    driver.stop()


@pytest.fixture(scope="module")
def s3_folder_run(s3_catalogue, config_file, tmp_path_factory):
    """The local copy of the catalogue on S3, on one local node."""
    folder = tmp_path_factory.mktemp("s3-folder")
    url = str(folder / "local.zarr")
    args = ["run", "--catalogue", str(s3_catalogue), "--config", str(config_file)]
    driver = Driver(folder, "alone", *args, "--output", url, "-q")
    yield driver, url
    driver.stop()


class FailThenResume:
    """A run whose worker cannot read the only source, on any attempt (``DATAGEN_FAULT``);
    what it left (the attempts' marker, the store's counts); then ``--resume`` without the
    fault and the store's counts again. In a thread, beside the other runs and tests."""

    def __init__(self, s3: str, config_file: Path, folder: Path) -> None:
        fs = filesystem(s3)
        for path in (CATALOGUE / "001").iterdir():
            fs.put_file(str(path), f"cluster/unreachable/001/{path.name}")
        self.url, self.options = "s3://cluster/unreachable.zarr", s3_options(s3)
        self.folder, self.marker = folder, folder / "attempts"
        args = ["run", "--catalogue", "s3://cluster/unreachable/", "--config", str(config_file)]
        self.args = [*args, "--output", self.url, "--endpoint-url", s3, "--num-cpus", "1", "-q"]
        self.drivers: list[Driver] = []
        self.lock, self.stopping = threading.Lock(), False
        self.failing = self.resumed = None
        self.attempts: list[str] = []
        self.after_failure = self.after_resume = None
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._go, daemon=True)
        self.thread.start()

    def _run(self, name: str, *args: str, extra: dict[str, str] | None = None):
        with self.lock:
            if self.stopping:
                raise RuntimeError("stopped before the run started")
            self.drivers.append(Driver(self.folder, name, *self.args, *args, extra=extra))
        return self.drivers[-1].result()

    def _go(self) -> None:
        try:
            fault = {"DATAGEN_FAULT": f"001:reading:{self.marker}"}
            self.failing = self._run("failing", extra=fault)
            if self.marker.exists():
                self.attempts = self.marker.read_text().splitlines()
            self.after_failure = store_info(self.url, **self.options)
            self.resumed = self._run("resumed", "--resume")
            self.after_resume = store_info(self.url, **self.options)
        except BaseException as err:  # raised again in the test that reads this
            self.error = err

    def wait(self) -> FailThenResume:
        self.thread.join(2 * 600 + 60)
        assert not self.thread.is_alive(), "the failing run or its resume did not end"
        return self

    def stop(self) -> None:
        with self.lock:
            self.stopping = True
        try:
            stop_all(self.drivers)
        finally:
            self.thread.join(60)


@pytest.fixture(scope="module")
def unreachable_runs(s3, config_file, tmp_path_factory):
    runs = FailThenResume(s3, config_file, tmp_path_factory.mktemp("unreachable"))
    yield runs
    runs.stop()


class NodeLoss:
    """A run on a head with no CPUs and two worker nodes of 1 CPU each (127.0.0.3, .4), into
    a local store that every node sees (``--shared-filesystem``: they share this machine's
    disk). The worker writing object 001 holds half-way through its arrays (``DATAGEN_FAULT``
    ``writing+hold``); in a thread, once it does, its node is killed (SIGKILL): its raylet
    first (the held worker's parent), then every other process of that node, its workers and
    agents. Records which node that was and what a reader of the store saw meanwhile."""

    def __init__(self, catalogue: Path, config_file: Path, folder: Path) -> None:
        self.marker, self.url = folder / "held", folder / "lost.zarr"
        self.nodes = Nodes()
        self.driver: Driver | None = None
        self.killed: str | None = None  # the address of the node killed
        self.node_processes: list[int] = []
        self.left: list[int] = []  # the killed node's processes found after the kill
        self.half_written = False  # whether arrays of 001 lay in the store while it held
        self.seen_while_held: list[str] | None = None  # the tasks a reader saw committed
        self.error: BaseException | None = None
        args = ["run", "--catalogue", str(catalogue), "--config", str(config_file), "-q"]
        self.args = [*args, "--output", str(self.url), "--shared-filesystem"]
        self.thread = threading.Thread(target=self._go, daemon=True)
        self.thread.start()

    def _go(self) -> None:
        try:
            self.nodes.start(self.nodes.command(HEAD, 0))
            workers = [self.nodes.command(ip, 1) for ip in ("127.0.0.3", "127.0.0.4")]
            hold = {"DATAGEN_FAULT": f"001:writing+hold:{self.marker}"}
            self.nodes.start(*workers, extra=hold)  # the fault: in the workers' environment
            self.driver = Driver(
                self.marker.parent,
                "lost",
                *self.args,
                "--address",
                self.nodes.address,
                cluster=True,
            )
            held = self._held_worker()
            self.half_written = (self.url / "objects" / "001").is_dir()
            self.seen_while_held = [c.id for c in open_dataset(self.url).commits]
            self.killed = next(ip for ip in self.nodes.temps if held in self.nodes.processes(ip))
            self.node_processes = self.nodes.processes(self.killed)
            raylet = parent(held)
            assert raylet in self.node_processes
            kill_all([raylet])
            kill_all(self.node_processes)
            deadline = time.monotonic() + 10
            while (left := self.nodes.processes(self.killed)) and time.monotonic() < deadline:
                time.sleep(0.1)
            self.left = left
        except BaseException as err:  # raised again in the test that reads this
            self.error = err

    def _held_worker(self) -> int:
        """The process id the held worker wrote into the marker (waited for: 180 s at most,
        or until the driver stops)."""
        assert self.driver is not None
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline and self.driver.process.poll() is None:
            if self.marker.exists() and (text := self.marker.read_text()).endswith("\n"):
                return int(text)
            time.sleep(0.1)
        raise AssertionError("no worker held object 001: " + self.driver.stderr.read_text())

    def wait(self) -> NodeLoss:
        self.thread.join(240)
        assert not self.thread.is_alive(), "the node was not killed"
        if self.error is not None:
            raise self.error
        return self

    def stop(self) -> None:
        self.thread.join(240)
        try:
            if self.driver is not None:
                self.driver.stop()
        finally:
            self.nodes.stop()


def parent(pid: int) -> int:
    """The id of the process that ``pid``'s parent is (from /proc)."""
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])


@pytest.fixture(scope="module")
def node_lost_run(catalogue, config_file, tmp_path_factory):
    run = NodeLoss(catalogue, config_file, tmp_path_factory.mktemp("node-lost"))
    yield run
    run.stop()


def same_arrays(a: str, b: str, options_a: dict, options_b: dict) -> None:
    """Two stores hold the same objects with the same array contents (their commits' hashes)."""
    left, right = open_dataset(a, **options_a), open_dataset(b, **options_b)
    assert [c.id for c in left.objects] == [c.id for c in right.objects]
    for x, y in zip(left.objects, right.objects, strict=True):
        assert x.arrays == y.arrays, x.object_id
        assert x.checksum == y.checksum


def test_listing_a_large_url_catalogue_reads_no_source(monkeypatch):
    import fsspec
    from fsspec.implementations.memory import MemoryFileSystem

    from gpnet_datagen.datagen.catalogue import object_ids, resolve_catalogue

    fs = fsspec.filesystem("memory")
    root = f"/big-{os.getpid()}"
    for k in range(5000):
        fs.pipe_file(f"{root}/{k // 100:03d}/{k:05d}.obj", b"v 0 0 0\n")
    fs.pipe_file(f"{root}/notes.md", b"#")

    def no_reads(*args, **kwargs):
        raise AssertionError("listing read a source")

    monkeypatch.setattr(MemoryFileSystem, "cat_file", no_reads)
    monkeypatch.setattr(MemoryFileSystem, "_open", no_reads)
    catalogue = resolve_catalogue(f"memory://{root}/")
    assert len(catalogue.entries) == 5000 and catalogue.skipped == [f"memory://{root}/notes.md"]
    assert {e.transport for e in catalogue.entries} == {"bytes"}  # memory is this process's
    ids = object_ids(catalogue.entries)
    assert ids[:2] == ["00000", "00001"] and len(set(ids)) == 5000
    globbed = resolve_catalogue(f"memory://{root}/00[12]/*.obj")
    assert len(globbed.entries) == 200
    fs.rm(root, recursive=True)


def test_a_memory_catalogue_travels_to_workers_as_bytes(config_file, tmp_path):
    """Ray workers are other processes: they cannot see this process's memory filesystem, so
    the driver must send them the bytes of each source (a URDF and the mesh beside it)."""
    import fsspec

    from gpnet_datagen.datagen.catalogue import object_ids, resolve_catalogue
    from gpnet_datagen.datagen.driver import run
    from gpnet_datagen.datagen.presets import build_config

    fs = fsspec.filesystem("memory")
    root = f"/meshes-{os.getpid()}"
    for path in (CATALOGUE / "001").iterdir():
        fs.pipe_file(f"{root}/001/{path.name}", path.read_bytes())
    catalogue = resolve_catalogue(f"memory://{root}/")
    config = build_config("mini", config_file)
    url = str(tmp_path / "memory.zarr")
    summary = run(
        catalogue.entries, object_ids(catalogue.entries), config, 0, url, num_cpus=1, progress=False
    )
    assert summary.errors == [] and summary.objects.ok == 1
    assert summary.transports == {"bytes": 1, "url": 0}
    ds = open_dataset(url)
    assert ds.objects[0].source == f"memory://{root}/001/001.urdf"
    fs.rm(root, recursive=True)


def test_a_node_without_the_catalogue_annotates_every_object_into_s3(
    runs, single_node_run, s3, catalogue
):
    drivers, url, refused_output = runs
    options = s3_options(s3)
    done = drivers["done"].result()
    assert done.returncode == 0, done.stdout + done.stderr
    assert "3 sent as bytes by the driver" in done.stdout
    skipped = next(line for line in done.stdout.splitlines() if line.startswith("skipped "))
    assert "neither meshes nor URDFs" in skipped and "meshes/README.txt" in skipped
    assert "secret" not in (done.stdout + done.stderr).lower()
    info = store_info(url, **options)
    assert info["objects_ok"] == 2
    assert info["failures"] == [{"object": "168", "reason": "non_finite_vertices"}]
    assert validate_store(url, **options) == []
    ds = open_dataset(url, **options)
    assert {c.source for c in ds.objects} == {
        f"{catalogue}/001/001.urdf",
        f"{catalogue}/003/003.urdf",
    }
    manifest = ds.manifest
    assert manifest.catalogue is not None and manifest.catalogue.entries == 3
    assert (
        "endpoint" not in manifest.model_dump_json() and "secret" not in manifest.model_dump_json()
    )
    # the same seed on one local node gives the same arrays
    single_node, local = single_node_run
    alone = single_node.result()
    assert alone.returncode == 0, alone.stderr
    same_arrays(url, local, options, {})

    # a local output on this cluster is refused before any work
    refused = drivers["refused"].result()
    assert refused.returncode == 2
    assert "s3://" in refused.stderr and "--shared-filesystem" in refused.stderr
    assert not refused_output.exists()


def test_a_catalogue_on_s3_is_read_by_the_workers(s3_cluster_run, s3_folder_run, s3):
    cluster_run, url = s3_cluster_run
    options = s3_options(s3)
    done = cluster_run.result()
    assert done.returncode == 0, done.stdout + done.stderr
    # three read by the workers; the lost mesh's URDF was sent again as bytes by the driver,
    # which saw its mesh missing too, so that verdict is committed
    assert "read by workers from their URL" in done.stdout
    info = store_info(url, **options)
    assert info["objects_ok"] == 3
    assert info["failures"] == [{"object": "lost", "reason": "missing_file"}]
    ds = open_dataset(url, **options)
    assert "s3://cluster/meshes/001/001.urdf" in {c.source for c in ds.objects}
    assert validate_store(url, **options) == []
    # the same meshes from a local folder give the same arrays
    folder_run, local = s3_folder_run
    alone = folder_run.result()
    assert alone.returncode == 0, alone.stderr
    same_arrays(url, local, options, {})


def test_a_worker_that_cannot_read_its_source_is_retried_reported_then_resumed(
    unreachable_runs,
):
    runs = unreachable_runs.wait()
    failing = runs.failing
    assert failing is not None, runs.error
    assert failing.returncode == 1, failing.stderr
    assert "a worker cannot read the source" in failing.stdout
    assert len(runs.attempts) == 4  # the first try and 3 retries
    # the store's counts as the failing run left them, read before the resume started
    assert runs.after_failure is not None, runs.error
    assert runs.after_failure["objects_ok"] == 0  # reported, not committed
    assert runs.after_failure["objects_failed"] == 0
    resumed = runs.resumed
    assert resumed is not None and runs.after_resume is not None, runs.error
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert runs.after_resume["objects_ok"] == 1


def test_resume_with_another_catalogue_is_refused(single_node_run, catalogue, config_file):
    single_node, url = single_node_run  # a store made from the whole catalogue folder
    assert single_node.result().returncode == 0
    common = ["--config", str(config_file), "--output", url, "--num-cpus", "1", "-q"]
    other = datagen("run", "--catalogue", str(catalogue / "003"), *common, "--resume")
    assert other.returncode == 2
    assert "another catalogue" in other.stderr
    assert "Ray" not in other.stderr  # refused from the manifest, before Ray starts


def test_a_node_lost_mid_run_costs_only_its_tasks_retried(node_lost_run, single_node_run):
    run = node_lost_run.wait()
    assert run.half_written and run.seen_while_held is not None
    assert "001" not in run.seen_while_held  # its arrays lay there, uncommitted: not seen
    done = run.driver.result()
    assert done.returncode == 0, done.stdout + done.stderr
    assert "retried because a node died: 1, a worker died: 0" in done.stdout
    assert run.left == [] and len(run.node_processes) >= 3  # its raylet, agents and workers
    assert validate_store(str(run.url)) == []
    single_node, reference = single_node_run
    assert single_node.result().returncode == 0
    digest = store_info(run.url, with_digest=True)["data_sha256"]
    assert digest == store_info(reference, with_digest=True)["data_sha256"]
