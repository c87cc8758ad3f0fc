"""Shared shapes and closed-form truths for the tests."""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import sysconfig
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pybullet_data
import pytest
import trimesh
from scipy.stats import norm

from gpnet_datagen.schemas import ForceClosureConfig

CATALOGUE = Path(pybullet_data.getDataPath()) / "random_urdfs"
CONSTRAINTS = Path(__file__).resolve().parents[1] / "constraints.txt"

# Ray in tests: no usage reports, and every node address on loopback. Ray turns 127.0.0.1 into
# the machine's reachable address unless clusters are off, which pins a single node to
# loopback (its ports then listen on 127.0.0.1 only). Token authentication stays on.
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")


def pinned_versions() -> dict[str, str]:
    """Distribution name (lower case) to the exact version constraints.txt pins."""
    from gpnet_datagen.storage.software import pinned_versions as parse

    return parse(CONSTRAINTS.read_text())


def moved_from_pins() -> str:
    """For the message of a ``pinned`` test: which of the dependencies that can change the
    bytes are installed at other versions than constraints.txt pins."""
    from gpnet_datagen.storage.software import BYTE_DEPENDENCIES, moved_from

    moved = moved_from(pinned_versions())
    named = [f"{n} {moved[n][1]} (pinned {moved[n][0]})" for n in moved if n in BYTE_DEPENDENCIES]
    if not named:
        return "these figures were made with constraints.txt, whose versions are installed"
    return "these figures were made with constraints.txt; installed here: " + ", ".join(named)


def small_config():
    """A run config small enough for tests: 40 grasps, 2 poses, 3 views per pose."""
    from gpnet_datagen.schemas.config import RunConfig

    return RunConfig.model_validate(
        {
            "annotation": {"sampling": {"target_grasps": 40}, "stable_poses": {"max_poses": 2}},
            "cameras": {"views_per_pose": 3},
        }
    )


def write_small_store(url: str, indices: tuple[int, ...], seed: int = 0, config=None):
    """A store of catalogue objects ``indices`` annotated and rendered with ``config``
    (default :func:`small_config`); returns the open store."""
    from gpnet_datagen.render import render_views
    from gpnet_datagen.storage.writer import create_store, write_object
    from gpnet_datagen.workers import annotate_object

    config = config or small_config()
    store = create_store(url, config, seed)
    for index in indices:
        record = annotate_object(catalogue_urdf(index), config.annotation, seed)
        write_object(store, record, render_views(record, config.cameras, config.render, seed, 0.0))
    return store


def catalogue_urdf(index: int) -> Path:
    """The URDF of ``random_urdfs/NNN`` in the embedded default catalogue."""
    return CATALOGUE / f"{index:03d}" / f"{index:03d}.urdf"


def p_friction_at_least(tan_theta: np.ndarray | float, config: ForceClosureConfig) -> np.ndarray:
    """P(μ >= tan θ) for μ ~ N(mean, sqrt(variance)) clipped at 0 (SPEC §4).

    The clipped draw is 0 with the probability mass below 0, and 0 >= tan θ only for θ = 0
    exactly, which noise never yields; so for tan θ >= 0 this is the unclipped tail."""
    tan_theta = np.maximum(np.asarray(tan_theta, dtype=float), 1e-12)
    return norm.sf((tan_theta - config.friction_mean) / config.friction_sigma)


def wedge(alpha: float, half_width: float = 0.03, height: float = 0.04, depth: float = 0.06):
    """A prism whose two side faces lean by ``alpha`` (rad) from the planes normal to x.

    Cross-section in x-z: half-width ``half_width`` at z = 0, narrowing upwards; extruded
    along y. A grasp along x through z = 0 meets both faces at contact angle ``alpha``.
    """
    h, t = height / 2, math.tan(alpha)
    section = [
        (-(half_width + h * t), -h),
        (half_width + h * t, -h),
        (half_width - h * t, h),
        (-(half_width - h * t), h),
    ]
    points = [(x, y, z) for x, z in section for y in (-depth / 2, depth / 2)]
    return trimesh.convex.convex_hull(np.array(points))


@pytest.fixture(scope="session")
def catalogue() -> Path:
    return CATALOGUE


FOUR_OBJECTS = ("000", "001", "003", "168")


@pytest.fixture(scope="session")
def four_objects(tmp_path_factory) -> Path:
    """Four default-catalogue objects, one of them the NaN-vertex mesh (the driver's and the
    faults' tests share it, and the mini run of it)."""
    folder = tmp_path_factory.mktemp("four-objects")
    for name in FOUR_OBJECTS:
        shutil.copytree(CATALOGUE / name, folder / name)
    return folder


@pytest.fixture(scope="session")
def mini_of_four(four_objects, tmp_path_factory) -> tuple[str, str]:
    """An undisturbed mini run of :func:`four_objects` on two workers, made once for every
    test that compares with it or reads it: (store URL, what the run printed)."""
    import contextlib
    import io

    from gpnet_datagen.datagen.cli import main

    url = str(tmp_path_factory.mktemp("mini") / "mini.zarr")
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        argv = ["run", "--num-cpus", "2", "--quiet", "--catalogue", str(four_objects)]
        assert main([*argv, "--output", url]) == 0
    return url, printed.getvalue()


def driver_command(catalogue: Path, url: str) -> list[str]:
    """``datagen run`` on one CPU as a separate driver process."""
    return [
        sys.executable,
        "-m",
        "gpnet_datagen.datagen.cli",
        "run",
        "--num-cpus",
        "1",
        "--quiet",
        "--catalogue",
        str(catalogue),
        "--output",
        url,
    ]


def kill_driver_after(
    command: list[str], commits: Path, count: int, seconds: float, tasks: str = "*"
) -> int:
    """Start the driver ``command``, SIGKILL it (and then its Ray processes, by id) once
    ``count`` commits of ``tasks`` (a glob of their ids) lie in ``commits`` or ``seconds``
    pass; the commits there then."""
    driver = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + seconds
    pattern = f"{tasks}/zarr.json"
    while time.monotonic() < deadline and len(list(commits.glob(pattern))) < count:
        time.sleep(0.05)
    tree = descendants(driver.pid)
    os.kill(driver.pid, signal.SIGKILL)
    driver.wait(timeout=30)
    kill_all(tree)  # whatever of its Ray processes outlived it
    return len(list(commits.glob(pattern)))


def descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (take it before killing ``pid``: orphans are re-parented)."""
    out = subprocess.run(["ps", "-eo", "pid,ppid"], capture_output=True, text=True).stdout
    children: dict[int, list[int]] = {}
    for line in out.splitlines()[1:]:
        child, parent = (int(x) for x in line.split())
        children.setdefault(parent, []).append(child)
    found, stack = [], [pid]
    while stack:
        for child in children.get(stack.pop(), []):
            found.append(child)
            stack.append(child)
    return found


def kill_all(pids: list[int]) -> None:
    """SIGKILL each of ``pids`` that is still there."""
    from gpnet_datagen.datagen.bench.bench_scaling import kill_all as kill

    kill(pids)


def installed_script(name: str) -> str:
    """The console script ``name`` (``ray``, ``datagen``) of this interpreter's environment,
    from its own scripts folder: a virtual environment run as ``venv/bin/python -m pytest``
    without being activated has none of them on PATH."""
    path = Path(sysconfig.get_path("scripts")) / name
    if not path.exists():
        pytest.fail(f"{name} is not installed beside {sys.executable} ({path})")
    return str(path)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def processes_under(marker: str) -> list[int]:
    """Processes whose command line names ``marker``, and all their descendants."""
    from gpnet_datagen.datagen.bench.bench_scaling import processes_naming

    return processes_naming([marker])


@contextlib.contextmanager
def moto_s3(credentials: dict[str, str], bucket: str) -> Iterator[str]:
    """moto's S3 server on loopback with ``bucket``, the AWS variables of ``credentials`` in
    this process's environment while it runs (Ray's workers inherit them; restored after);
    yields its endpoint URL. moto keeps buckets per process: each module names its own."""
    import s3fs
    from moto.server import ThreadedMotoServer

    saved = {k: os.environ.get(k) for k in credentials}
    os.environ.update(credentials)
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    try:
        endpoint = f"http://127.0.0.1:{server._server.server_port}"
        s3fs.S3FileSystem(client_kwargs={"endpoint_url": endpoint}).mkdir(bucket)
        yield endpoint
    finally:
        server.stop()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@contextlib.contextmanager
def ray_in_process(num_cpus: int = 2) -> Iterator:
    """Ray of ``num_cpus`` CPUs started by this process on loopback (a run uses the Ray its
    process holds); its shutdown stops every process it started."""
    import ray

    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    ray.init(
        num_cpus=num_cpus,
        include_dashboard=False,
        _node_ip_address="127.0.0.1",
        log_to_driver=False,
        configure_logging=False,
    )
    try:
        yield ray
    finally:
        ray.shutdown()


@pytest.fixture(scope="module")
def _module_ray() -> Iterator[contextlib.ExitStack]:
    """The Ray that :func:`held_ray` starts for a module, stopped at the module's end."""
    with contextlib.ExitStack() as held:
        yield held


@pytest.fixture
def held_ray(_module_ray: contextlib.ExitStack) -> None:
    """Ray of 2 CPUs on loopback held by this process for the tests of a module whose runs
    need no Ray of their own (a run uses the Ray its process holds, as it is): started by
    the first such test, not once a run, and stopped at the module's end or by
    :func:`own_ray`. Tests that compare worker counts, inject a fault through the workers'
    environment or count Ray's processes start their own."""
    import ray

    if not ray.is_initialized():
        _module_ray.enter_context(ray_in_process(2))


@pytest.fixture
def own_ray(_module_ray: contextlib.ExitStack) -> None:
    """No Ray held by this process when the test starts: its runs start their own, whose
    workers inherit the environment the test sets (an injected fault)."""
    _module_ray.close()
