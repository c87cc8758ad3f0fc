"""``datagen bench`` (also ``benchmarks/run.py``): the whole service measured on this machine,
every figure beside its baseline from the same run.

    datagen bench [--quick] [--objects N] [--scenes N] [--json FILE]

The scene figures (arranged scenes, SPEC §9) come from :mod:`datagen.bench_scenes`.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import tempfile
import threading
import time
import warnings
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from gpnet_datagen.datagen.bench_scenes import (
    Annotations,
    arranged,
    print_scenes,
    print_units,
    scene_bench,
)
from gpnet_datagen.datagen.catalogue import default_catalogue
from gpnet_datagen.render.depth import RayCastRenderer
from gpnet_datagen.render.tinyrenderer import TinyRenderer
from gpnet_datagen.render.views import iter_views
from gpnet_datagen.render.world import RenderWorld
from gpnet_datagen.schemas import MeshError
from gpnet_datagen.schemas.config import RunConfig
from gpnet_datagen.storage.encoded_views import EncodedViews
from gpnet_datagen.storage.info import store_info
from gpnet_datagen.storage.reader import open_dataset
from gpnet_datagen.storage.targets import dense_targets
from gpnet_datagen.storage.writer import create_store, write_object
from gpnet_datagen.workers.annotate import annotate_object
from gpnet_datagen.workers.antipodal import sample_grasps
from gpnet_datagen.workers.force_closure import draw_perturbations, robust_epsilon
from gpnet_datagen.workers.mesh_io import load_source
from gpnet_datagen.workers.prepare import prepare_mesh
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
    record = annotate_object(path, config.annotation, seed, object_id=path.parent.name, clock=clock)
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
        "prepare": clock["prepare"],
        "stable_poses": clock["stable_poses"],
        "sampling_epsilon": clock["sampling_epsilon"],
        "collision_hinge": clock["collision_hinge"],
        "render": clock.get("render", 0.0),
        "label_projection": clock.get("labels", 0.0),
        "validate_write": clock["assemble"]
        + clock.get("validate", 0.0)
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
    end-to-end figure leaves it out."""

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
        from gpnet_datagen.storage.chunks import compress
        from gpnet_datagen.storage.encoded_views import encode_depth

        cpu, wall = time.process_time(), time.perf_counter()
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
        self.cpu += time.process_time() - cpu
        self.wall += time.perf_counter() - wall

    def flush(self) -> None:
        """Write the bytes of the views measured since the last flush as the store does: one
        file per image array of the object, each view's chunk after the other."""
        cpu = time.process_time()
        clock = time.perf_counter()
        for k, blobs in enumerate(zip(*self._pending, strict=True)):
            (self.folder / f"floor-{k}").write_bytes(b"".join(blobs))
        self.seconds["write"] += time.perf_counter() - clock
        self._pending = []
        self.cpu += time.process_time() - cpu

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
    the floors' own CPU time (all of it, the rays they rebuild too) is left out."""
    store = create_store(folder / f"{name}.zarr", config, 0)
    totals, views = dict.fromkeys(PHASES, 0.0), 0
    cpu = time.process_time()
    for path in paths:
        phase, n = pipeline(path, config, 0, store, renderer, floor)
        views += n
        for k in PHASES:
            totals[k] += phase[k]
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
    """Wall seconds of the same objects on 1 and 2 Ray workers (Ray start-up excluded), and the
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
        for cpus in (1, 2):
            url = str(folder / f"scale{cpus}.zarr")
            create_store(url, config, 0)
            ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False)
            try:
                task = ray.remote(process_object)
                # start every worker before the clock: one warm-up object per CPU at once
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
                if cpus == 2:  # each worker's own peak, after a paper object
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


def loader_rates(url: Path, reads: int) -> dict[str, float]:
    """Views per second with dense targets, one process: in random order and in store order;
    and the floor, the same decoding alone in random order: blosc on the view's two image
    chunks and on the blocks of its row chunks that hold its rows."""
    from numcodecs import blosc

    from gpnet_datagen.storage.chunks import decode_range, row_chunks
    from gpnet_datagen.storage.layout import ROW_CHUNK

    ds = open_dataset(url)
    order = np.random.default_rng(0).integers(0, len(ds), reads)
    out = {}
    for name, indices in (("random", order), ("in_order", np.arange(min(reads, len(ds))))):
        for i in indices[:20]:  # open every group first
            dense_targets(ds[int(i)])
        start = time.perf_counter()
        for i in indices:
            dense_targets(ds[int(i)])
        out[name] = len(indices) / (time.perf_counter() - start)
    images, ranges = [], []
    for i in order:
        k, j = ds._group_of(int(i))
        views = ds._handle(ds._groups[k][0])
        a, b = int(views.offsets[j]), int(views.offsets[j + 1])
        images += [
            (_stored_chunk(r, j), r.chunk_shape, r.dtype) for r in (views._depth, views._instance)
        ]
        for r in (views._ints, views._floats):
            row = r.chunk_shape[1] * r.dtype.itemsize
            for c in row_chunks(a, b, ROW_CHUNK):
                lo, hi = max(a - c * ROW_CHUNK, 0), min(b - c * ROW_CHUNK, ROW_CHUNK)
                ranges.append((_stored_chunk(r, c), lo * row, hi * row))
    start = time.perf_counter()
    for data, shape, dtype in images:
        blosc.decompress(data, np.empty(shape, dtype))
    for data, lo, hi in ranges:
        decode_range(data, lo, hi)
    out["floor"] = len(order) / (time.perf_counter() - start)
    return out


def _stored_chunk(reader: Any, k: int) -> bytes:
    """The compressed bytes of chunk ``k`` of a local sharded array, CRC32C cut off."""
    return reader.stored_now(k)


def torch_rates(
    url: Path, reads: int, workers: tuple[int, ...] = (1, 2, 4)
) -> dict[str, dict[int, float]]:
    """Views per second in batches of 8, shuffled, with each number of worker processes (their
    start-up left out), by path: ``dataloader``, a DataLoader over ``torch_views`` (the workers
    send the dense maps), and ``torch_loader`` (they send the stored arrays and rows, the
    maps are made here); empty without torch."""
    try:
        import torch
        from torch.utils.data import DataLoader
    except ImportError:
        return {}
    from gpnet_datagen.storage.torch_adapter import torch_loader, torch_views

    def loaders(n: int) -> dict[str, Any]:
        options = {"batch_size": 8, "shuffle": True, "num_workers": n}
        return {
            "dataloader": DataLoader(
                torch_views(url), generator=torch.Generator().manual_seed(0), **options
            ),
            "torch_loader": torch_loader(
                url, generator=torch.Generator().manual_seed(0), **options
            ),
        }

    out: dict[str, dict[int, float]] = {"dataloader": {}, "torch_loader": {}}
    for n in workers:
        with warnings.catch_warnings():  # 4 workers on fewer cores is the point here
            warnings.filterwarnings("ignore", message="This DataLoader will create")
            for name, loader in loaders(n).items():
                batches = iter(loader)
                next(batches)  # every worker started and serving
                count, start = 0, time.perf_counter()
                for batch in batches:
                    count += len(batch["depth"])
                    if count >= reads:
                        break
                out[name][n] = count / (time.perf_counter() - start)
                del batches
    return out


def usable(count: int, skip: int = 0) -> list[Path]:
    """The first ``count`` default-catalogue objects whose mesh prepares."""
    from gpnet_datagen.schemas import MeshConfig

    out = []
    for path in sorted(default_catalogue().glob("*/*.urdf"))[skip:]:
        try:
            prepare_mesh(load_source(path, "x"), MeshConfig(), np.random.default_rng(0))
        except MeshError:
            continue
        out.append(path)
        if len(out) == count:
            break
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="datagen bench", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="a smaller run (under a minute on 2 cores)"
    )
    parser.add_argument("--objects", type=int, help="objects end to end (default 10; quick 3)")
    parser.add_argument("--scenes", type=int, help="arranged scenes (default 10; quick 2)")
    parser.add_argument("--json", type=Path, help="write the figures to this file")
    args = parser.parse_args(argv)
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    n = args.objects or (3 if args.quick else 10)
    paper = RunConfig()
    if args.quick:  # fewer poses per object, the paper's numbers otherwise
        paper = RunConfig.model_validate({"annotation": {"stable_poses": {"max_poses": 4}}})
    mini = RunConfig.model_validate(
        {
            "annotation": {"stable_poses": {"max_poses": 2}, "sampling": {"target_grasps": 50}},
            "cameras": {"views_per_pose": 5},
        }
    )
    paths = usable(n)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        t0, driver_rss = time.perf_counter(), 0.0
        # 24 objects: a run of 12 took about 2 s on 2 workers, decided by whichever object
        # came last (the efficiency measured the tail, not the throughput)
        one, two, worker_rss = scaling(
            usable(6 if args.quick else 24, skip=n), mini, folder, paths[:2], paper
        )
        driver_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        floor_run = Floors(folder)
        views, cpu, phases, url = end_to_end(
            paths, paper, RayCastRenderer(), folder, "fast", floor_run
        )
        with TinyRenderer(paper.render.near, paper.render.far) as tiny:
            tiny_paths = paths[: max(1, n // 3)]
            tiny_views, tiny_cpu, _, _ = end_to_end(tiny_paths, paper, tiny, folder, "tiny")
        batched, looped, eps_speedup = epsilon_speedup(paths[0], paper)
        floor = floor_run.ms_per_view()
        info = store_info(url)
        loader = loader_rates(url, 200 if args.quick else 500)
        torch_figures = torch_rates(url, 200 if args.quick else 600)
        pool = paths if n >= 3 else usable(3)  # the objects the scenes draw from
        count = args.scenes or (2 if args.quick else 10)
        annotations = Annotations(pool, arranged(paper), 0)
        scenes = scene_bench(pool, paper, folder, count, objects=annotations)
        # scenes on furniture units (SPEC §10) of the same objects, against the table's
        units = {
            kind: scene_bench(
                pool, paper, folder, max(1, count // 2), support=kind, objects=annotations
            )
            for kind in ("desk", "shelf")
        }
        elapsed = time.perf_counter() - t0
    rate, tiny_rate = views / cpu, tiny_views / tiny_cpu
    total = sum(phases.values())
    figures = {
        "views_per_core_second": rate,
        "views_per_core_second_tinyrenderer": tiny_rate,
        "speedup_vs_tinyrenderer": rate / tiny_rate,
        "epsilon_batch_speedup": eps_speedup,
        "scaling_efficiency": (one / two) / 2,
        "worker_peak_rss_mb": worker_rss,
        "driver_peak_rss_mb": driver_rss,
        "bytes_per_view": info["bytes_per_view"],
        "loader_views_per_second": loader["random"],
        "loader_views_per_second_in_order": loader["in_order"],
        "loader_floor_views_per_second": loader["floor"],
        "torch_views_per_second_by_workers": torch_figures,
        "paper_scale_cpu_hours": PAPER_VIEWS / rate / 3600,
        "phases": {
            k: {
                "seconds": v,
                "share": v / total,
                "ms_per_view": 1e3 * v / views,
                "seconds_per_object": v / len(paths),
            }
            for k, v in phases.items()
        },
        "floors_ms_per_view": floor,
        "scenes": scenes,
        "scenes_on_units": units,
        "objects": len(paths),
        "views": views,
        "quick": args.quick,
        "seconds": elapsed,
    }
    _print(figures, batched, looped, one, two, len(paths), len(tiny_paths))
    print_scenes(scenes, figures)
    print_units(units, scenes)
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1))
    return 0


def _print(f: dict, batched: float, looped: float, one: float, two: float, n: int, nt: int) -> None:
    torch_rates = f["torch_views_per_second_by_workers"]
    torch_lines = {
        name: " / ".join(f"{v:.0f}" for v in rates.values()) + " views/s"
        for name, rates in torch_rates.items()
    } or dict.fromkeys(("dataloader", "torch_loader"), "not installed")
    rows = [
        ("labelled views per core-second", f"{f['views_per_core_second']:.1f}", ">= 100"),
        ("  same with TinyRenderer", f"{f['views_per_core_second_tinyrenderer']:.1f}", "baseline"),
        ("  speed-up vs TinyRenderer", f"{f['speedup_vs_tinyrenderer']:.2f}x", ">= 6x"),
        (
            "epsilon: batch vs per-grasp loop",
            f"{f['epsilon_batch_speedup']:.1f}x",
            f"{batched * 1e3:.0f} vs {looped * 1e3:.0f} ms",
        ),
        (
            "scaling 1 -> 2 workers",
            f"{f['scaling_efficiency']:.2f}",
            f">= 0.9 ({one:.1f} s vs {two:.1f} s)",
        ),
        ("worker peak RSS", f"{f['worker_peak_rss_mb']:.0f} MB", "<= 400 MB"),
        ("driver peak RSS", f"{f['driver_peak_rss_mb']:.0f} MB", ""),
        ("bytes per view", f"{f['bytes_per_view'] / 1e3:.1f} kB", "<= 250 kB"),
        (
            "loader, dense targets, random",
            f"{f['loader_views_per_second']:.0f} views/s",
            f">= 500 (floor {f['loader_floor_views_per_second']:.0f}: the same decoding alone)",
        ),
        ("  same, in store order", f"{f['loader_views_per_second_in_order']:.0f} views/s", ""),
        (
            "DataLoader(torch_views), 1/2/4 w.",
            torch_lines["dataloader"],
            f"{os.cpu_count()} cores; workers send dense maps",
        ),
        ("torch_loader, 1/2/4 workers", torch_lines["torch_loader"], "the same batches"),
        ("paper scale (260,340 views)", f"{f['paper_scale_cpu_hours']:.2f} CPU-hours", "<= 0.75"),
    ]
    print(
        f"{n} objects, {f['views']} views end to end (TinyRenderer on {nt}); "
        f"{f['seconds']:.0f} s in all"
    )
    for name, value, target in rows:
        print(f"{name:<36}{value:>20}   {target}")
    floor = f["floors_ms_per_view"]
    floors = {
        "render": floor["render"],  # the raw embree cast of the same rays
        "validate_write": floor["compress"] + floor["write"],  # the codec and the disk alone
    }
    targets = {"render": 4.0, "label_projection": 0.7, "validate_write": 1.5}  # ms per view
    print(
        f"\n{'phase':<20}{'share':>8}{'ms/view':>10}{'s/object':>10}{'floor ms':>10}"
        f"{'x floor':>9}{'target':>9}"
    )
    for name, p in f["phases"].items():
        line = (
            f"{name:<20}{p['share']:>8.1%}{p['ms_per_view']:>10.2f}{p['seconds_per_object']:>10.3f}"
        )
        if name in floors:
            line += f"{floors[name]:>10.2f}{p['ms_per_view'] / max(floors[name], 1e-9):>8.1f}x"
        elif name in targets:
            line += f"{'':>19}"
        if name in targets:
            line += f"{'<= ' + format(targets[name], '.1f'):>9}"
        print(line)
    print(
        "floors, same run: render = embree alone on the renderer's rays; validate_write = "
        f"blosc alone ({floor['compress']:.2f} ms) + writing its bytes ({floor['write']:.2f} ms)"
    )


if __name__ == "__main__":
    raise SystemExit(main())
