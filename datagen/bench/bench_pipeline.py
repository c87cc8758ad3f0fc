"""What ``datagen bench`` times of one object: the task's own stages through their clock
hooks (``annotate_object``, the view loop, encoding and ``write_object``), the floors of the
same work (raw embree, blosc and file writes on the very same views) and ε batched against
a loop."""

from __future__ import annotations

import time
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from gpnet_datagen.render.views import iter_views
from gpnet_datagen.render.world import RenderWorld
from gpnet_datagen.schemas.config import RunConfig
from gpnet_datagen.schemas.records import ObjectAnnotation
from gpnet_datagen.storage.allocator import keep_freed_memory, opencv_threads
from gpnet_datagen.storage.chunks import compress
from gpnet_datagen.storage.encoded_views import EncodedViews, encode_depth
from gpnet_datagen.storage.writer import create_store, write_object
from gpnet_datagen.workers.annotate import annotate_object
from gpnet_datagen.workers.grasps.antipodal import sample_grasps
from gpnet_datagen.workers.grasps.force_closure import draw_perturbations, robust_epsilon
from gpnet_datagen.workers.mesh.mesh_io import load_source
from gpnet_datagen.workers.mesh.prepare import prepare_mesh
from gpnet_datagen.workers.timing import timed

PAPER_OBJECTS, PAPER_VIEWS = 1_400, 260_340
PHASES = (
    "prepare",
    "stable_poses",
    "sampling_epsilon",
    "collision_hinge",
    "render",
    "label_projection",
    "validate_write",
)


def bench_id(path: Path) -> str:
    """A bench object's id: its folder's for a catalogue URDF (``000/000.urdf``), else its
    file's stem (the scan-like meshes share a folder)."""
    return path.parent.name if path.suffix == ".urdf" else path.stem


def pipeline(
    path: Path,
    config: RunConfig,
    seed: int,
    store: Any,
    renderer: Any,
    floor: Floors | None = None,
) -> tuple[dict, int]:
    """One object through the task's own stages (``annotate_object``, ``iter_views``, the
    encoding and ``write_object``), timed by their clock hooks; returns (seconds per phase,
    views). With ``floor``, every view's floors are measured too, apart from the clocks."""
    clock: dict[str, float] = {}
    record = annotate_object(
        path,
        config.annotation,
        seed,
        object_id=bench_id(path),
        clock=clock,
        exact_pieces=False,  # as the task: scenes make the pieces where their certificate fails
    )
    t, views = views_and_write(record, config, seed, store, renderer, floor, clock)
    return {
        "prepare": clock["prepare"],
        "stable_poses": clock["stable_poses"],
        "sampling_epsilon": clock["sampling_epsilon"],
        "collision_hinge": clock["collision_hinge"],
        "render": t["render"],
        "label_projection": t["label_projection"],
        "validate_write": clock["assemble"] + t["validate_write"],
    }, views


def views_and_write(
    record: ObjectAnnotation,
    config: RunConfig,
    seed: int,
    store: Any,
    renderer: Any,
    floor: Floors | None = None,
    clock: dict[str, float] | None = None,
) -> tuple[dict[str, float], int]:
    """The views of an annotated object (``iter_views``), encoded as they come and written
    (``write_object``), as a task makes them: (seconds of "render", "label_projection" and
    "validate_write", the annotation's own validation left out; views). ``clock`` gathers
    the hooks' seconds (a fresh one where None); with ``floor``, every view's floors are
    measured too, apart from the clocks."""
    clock = {} if clock is None else clock
    observe = None if floor is None else partial(floor.measure, renderer)
    rendered = iter_views(
        record,
        config.cameras,
        config.render,
        seed,
        config.annotation.table.top_z,
        clock=clock,
        renderer=renderer,
        observe=observe,
    )
    before = sum(clock.get(k, 0.0) for k in ("render", "labels", "validate"))
    start = time.perf_counter()
    measured = floor.wall if floor is not None else 0.0
    views = EncodedViews.of(record.object_id, rendered)
    consumed = time.perf_counter() - start
    if floor is not None:  # the floors' own seconds are not the encoder's
        consumed -= floor.wall - measured
        floor.flush()
    after = sum(clock.get(k, 0.0) for k in ("render", "labels", "validate"))
    with timed(clock, "write"):
        write_object(store, record, views)
    t = {
        "render": clock.get("render", 0.0),
        "label_projection": clock.get("labels", 0.0),
        "validate_write": clock.get("validate", 0.0)
        + max(consumed - (after - before), 0.0)  # encoding each view as it comes
        + clock["write"],
    }
    return t, len(views)


class Floors:
    """What this machine can do at best for the same work as the timed phases, on the very
    same views: the raw embree cast of the rays the renderer casts, the raw blosc compression
    of the same depth steps and instance map (the store's codec), and the raw write of those
    compressed bytes, an object's in one file per image array as the store's shards hold
    them (:meth:`flush` after each object). Sums in seconds; :meth:`ms_per_view` averages them.
    ``cpu`` is the CPU time of every measurement, rebuilding the rays included: the
    end-to-end figure leaves it out. It is this thread's CPU time (the floors run here):
    the process's clock took up to milliseconds a call right after an embree cast on a
    loaded 2-core machine, and its first read in :meth:`measure` fell outside ``wall``, so
    that time was counted as the encoder's."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.seconds = {"render": 0.0, "compress": 0.0, "write": 0.0}
        self.views = 0
        self.cpu = 0.0
        self.wall = 0.0  # seconds inside measure(), to take out of the clock around it
        self._pending: list[list[bytes]] = []

    def measure(
        self,
        renderer: Any,
        world: RenderWorld,
        camera: Any,
        depth: np.ndarray,
        instance: np.ndarray,
    ) -> None:
        wall = time.perf_counter()  # first: every read of the clocks lies inside it
        cpu = time.thread_time()
        rays = renderer.rays(world, camera)
        if rays is not None:
            caster = renderer.caster(world.mesh)
            clock = time.perf_counter()
            caster.distances(rays[1], rays[2])
            self.seconds["render"] += time.perf_counter() - clock
        steps = encode_depth(depth)
        clock = time.perf_counter()
        blobs = [compress(steps), compress(instance)]  # the store's codec
        self.seconds["compress"] += time.perf_counter() - clock
        self._pending.append(blobs)
        self.views += 1
        self.cpu += time.thread_time() - cpu
        self.wall += time.perf_counter() - wall

    def flush(self) -> None:
        """Write the bytes of the views measured since the last flush as the store does: one
        file per image array of the object, each view's chunk after the other."""
        cpu = time.thread_time()
        clock = time.perf_counter()
        for k, blobs in enumerate(zip(*self._pending, strict=True)):
            (self.folder / f"floor-{k}").write_bytes(b"".join(blobs))
        self.seconds["write"] += time.perf_counter() - clock
        self._pending = []
        self.cpu += time.thread_time() - cpu

    def ms_per_view(self) -> dict[str, float]:
        return {k: 1e3 * v / max(self.views, 1) for k, v in self.seconds.items()}


def end_to_end(
    paths: list[Path],
    config: RunConfig,
    renderer: Any,
    folder: Path,
    name: str,
    floor: Floors | None = None,
):
    """The objects through :func:`pipeline`: (views, CPU seconds, seconds per phase, store);
    the floors' own CPU time (all of it, the rays they rebuild too) is left out. This
    process keeps freed memory for the next view and runs OpenCV in its thread only, as a
    worker's task does (:func:`datagen.task.process_object`)."""
    keep_freed_memory()
    threads = opencv_threads(1)
    store = create_store(folder / f"{name}.zarr", config, 0)
    totals, views = dict.fromkeys(PHASES, 0.0), 0
    cpu = time.process_time()
    try:
        for path in paths:
            phase, n = pipeline(path, config, 0, store, renderer, floor)
            views += n
            for k in PHASES:
                totals[k] += phase[k]
    finally:
        opencv_threads(threads)
    cpu = time.process_time() - cpu - (floor.cpu if floor else 0.0)
    return views, cpu, totals, folder / f"{name}.zarr"


def epsilon_speedup(path: Path, config: RunConfig) -> tuple[float, float, float]:
    """Seconds for ε of the same grasps: one batch, and one call per grasp (baseline)."""
    a = config.annotation
    raw = load_source(path, "bench")
    mesh = prepare_mesh(raw, a.mesh, np.random.default_rng(0)).mesh
    grasps = sample_grasps(mesh, a.sampling, a.force_closure, np.random.default_rng(0))
    centres, span = grasps.contacts.mean(axis=1), grasps.contacts[:, 1] - grasps.contacts[:, 0]
    axes = span / np.linalg.norm(span, axis=-1, keepdims=True)
    draws = draw_perturbations(a.force_closure, len(axes), np.random.default_rng(1))
    group = np.arange(len(axes))
    w, d = a.sampling.search_width, a.sampling.min_contact_distance
    start = time.perf_counter()
    batch = robust_epsilon(mesh, centres, axes, draws, group, w, d)
    batched = time.perf_counter() - start
    start = time.perf_counter()
    loop = [
        robust_epsilon(mesh, centres[i : i + 1], axes[i : i + 1], draws, group[i : i + 1], w, d)[0]
        for i in range(len(axes))
    ]
    looped = time.perf_counter() - start
    assert np.allclose(batch, loop), "the batch and the loop must agree"
    return batched, looped, looped / batched
