"""What ``datagen bench`` times of one object: the task's own stages through their clock
hooks (``annotate_object``, the view loop, encoding and ``write_object``), the floors of the
same work (raw embree, blosc and file writes on the very same views) and ε batched against
a loop."""

from __future__ import annotations

import json
import os
import struct
import tempfile
import time
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from numcodecs import blosc

from gpnet_datagen.render.views import iter_views
from gpnet_datagen.render.world import RenderWorld
from gpnet_datagen.schemas.config import RunConfig
from gpnet_datagen.schemas.records import ObjectAnnotation
from gpnet_datagen.storage.allocator import keep_freed_memory, opencv_threads
from gpnet_datagen.storage.chunks import compress
from gpnet_datagen.storage.encoded_views import IMAGE_ARRAYS, EncodedViews, encode_depth
from gpnet_datagen.storage.layout import commit_prefix, object_path, scene_path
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


def bench_record(
    path: Path, config: RunConfig, seed: int, clock: dict[str, float] | None = None
) -> ObjectAnnotation:
    """``path`` annotated as a run's task annotates it, its id :func:`bench_id`; ``clock``
    (optional) gathers the annotation's stage seconds."""
    return annotate_object(
        path,
        config.annotation,
        seed,
        object_id=bench_id(path),
        clock=clock,
        exact_pieces=False,  # as the task: scenes make the pieces where their certificate fails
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
    record = bench_record(path, config, seed, clock)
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
    if floor is not None:  # after the write's clock: the floor of every file it wrote
        floor.measure_store(store, record.object_id)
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
    same views: the raw embree cast of the rays the renderer casts; for validate + write,
    the store floor, "compression alone plus the write of its bytes" (:meth:`measure_store`
    after each object's write): the raw blosc compression (the store's codec and settings,
    :func:`storage.chunks.compress`) of every chunk of every array the phase stores, the
    same bytes in, and the raw write of all the files the store got, as many and as large,
    to the same disk. The images-only floor of before is kept beside it: the raw blosc
    compression of each view's two images chunks (its depth steps and instance map, as the
    store holds them) and the raw write of those bytes, an object's in one file per image array
    (:meth:`flush` after each object).
    Sums in seconds; :meth:`ms_per_view` and :meth:`store_ms_per_view` average them.
    ``cpu`` is the CPU time of every measurement, rebuilding the rays and reading the store
    included: the end-to-end figure leaves it out. It is this thread's CPU time (the floors
    run here): the process's clock took up to milliseconds a call right after an embree cast
    on a loaded 2-core machine, and its first read in :meth:`measure` fell outside ``wall``,
    so that time was counted as the encoder's."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.seconds = {
            "render": 0.0,
            "compress": 0.0,  # the images' chunks: both floors
            "write": 0.0,  # the images' bytes, one file per image array (images-only floor)
            "compress_rest": 0.0,  # every other chunk the store holds (store floor)
            "write_store": 0.0,  # every file the store got, metadata included (store floor)
        }
        self.views = 0
        self.cpu = 0.0
        self.wall = 0.0  # seconds inside measure(), to take out of the clock around it
        # the store floor's bytes and files against the store's own (they must be equal),
        # and how many of its compressed chunks differ from the store's (it must be none)
        self.sizes = {"floor_bytes": 0, "store_bytes": 0, "floor_files": 0, "store_files": 0}
        self.differing_chunks = 0
        self._pending: list[list[bytes]] = []
        self._images: dict[str, list[bytes]] = {}  # the last flushed object's image chunks
        self._objects = 0
        self.store_folder: Path | None = None  # where measure_store writes its files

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
        steps = encode_depth(depth)  # the store's two chunks of the view: steps, instance
        clock = time.perf_counter()
        blobs = [compress(steps), compress(instance)]  # the store's codec
        self.seconds["compress"] += time.perf_counter() - clock
        self._pending.append(blobs)
        self.views += 1
        self.cpu += time.thread_time() - cpu
        self.wall += time.perf_counter() - wall

    def flush(self) -> None:
        """Write the bytes of the views measured since the last flush as the images-only
        floor does: one file per image array of the object, each view's chunks after the
        other's. The chunks are kept for :meth:`measure_store`."""
        cpu = time.thread_time()
        (name,) = IMAGE_ARRAYS
        chunks = [b for blobs in self._pending for b in blobs]  # view by view, channel by channel
        clock = time.perf_counter()
        (self.folder / "floor-0").write_bytes(b"".join(chunks))
        self.seconds["write"] += time.perf_counter() - clock
        self._images = {name: chunks}
        self._pending = []
        self.cpu += time.thread_time() - cpu

    def measure_store(self, store: Any, object_id: str) -> None:
        """The store floor of the object just written to ``store`` (a local one) and flushed
        here: every file ``write_object`` made for it (its annotation group, its scene group
        and its commit) is read back, outside the clocks, and each blosc chunk in it decoded
        to the bytes the writer compressed. Then, clocked: those bytes compressed again as
        the store compresses them (an image array's chunks are the ones :meth:`measure`
        compressed, not compressed twice), and every file written as a plain new file of the
        same size in one folder: the compressed chunks, the metadata documents as the
        store's bytes, and zero bytes in place of each chunk's CRC32C and each shard's index.
        Not in the floor: the checks, the depth's conversion, the CRC32C, the packing, the
        metadata's making, the store's folders and its write-then-rename."""
        root = getattr(store, "root", None)
        if root is None or not Path(root).is_dir():
            raise TypeError(
                "Floors.measure_store: a local store only (its files are read back from disk), "
                f"not {type(store).__name__}"
            )
        cpu = time.thread_time()
        stored = _stored_files(Path(root), object_id)
        inputs: list[list[np.ndarray]] = []  # per file of chunks to compress: their bytes
        plans: list[tuple[str, Any, int]] = []  # per file: kind, what it holds, framing bytes
        originals: list[list[bytes]] = []
        for key, data, sharding in stored:
            if sharding is None:  # a metadata document: written as the store's bytes
                plans.append(("plain", data, 0))
                continue
            chunks, framing = _chunks_of(data, sharding, key)
            array = key.split("/c/")[0].rsplit("/", 1)[-1]
            if key.startswith(scene_path(object_id)) and array in IMAGE_ARRAYS:
                mine = self._images.get(array, [])
                self.differing_chunks += sum(a != b for a, b in zip(mine, chunks, strict=False))
                self.differing_chunks += abs(len(mine) - len(chunks))
                plans.append(("images", array, framing))
                continue
            plans.append(("chunks", len(inputs), framing))
            inputs.append([_decoded_input(c, key) for c in chunks])
            originals.append(chunks)
        clock = time.perf_counter()
        compressed = [[compress(a) for a in chunk_inputs] for chunk_inputs in inputs]
        self.seconds["compress_rest"] += time.perf_counter() - clock
        for mine, theirs in zip(compressed, originals, strict=True):
            self.differing_chunks += sum(a != b for a, b in zip(mine, theirs, strict=True))
        contents: list[list[bytes]] = []
        for kind, held, framing in plans:
            if kind == "plain":
                contents.append([held])
            else:
                blobs = self._images.get(held, []) if kind == "images" else compressed[held]
                contents.append([*blobs, bytes(framing)])
        if self.store_folder is None:  # this measurement's own: every file a new one
            self.store_folder = Path(tempfile.mkdtemp(prefix="store-floor-", dir=self.folder))
        self._objects += 1
        clock = time.perf_counter()
        for k, parts in enumerate(contents):
            (self.store_folder / f"{self._objects}-{k}").write_bytes(b"".join(parts))
        self.seconds["write_store"] += time.perf_counter() - clock
        self.sizes["floor_bytes"] += sum(len(p) for parts in contents for p in parts)
        self.sizes["floor_files"] += len(contents)
        self.sizes["store_bytes"] += sum(len(data) for _, data, _ in stored)
        self.sizes["store_files"] += len(stored)
        self.cpu += time.thread_time() - cpu

    def ms_per_view(self) -> dict[str, float]:
        """The images-only floor's parts (and render's), ms a view."""
        keys = ("render", "compress", "write")
        return {k: 1e3 * self.seconds[k] / max(self.views, 1) for k in keys}

    def store_ms_per_view(self) -> dict[str, float]:
        """The store floor's parts, ms a view: ``compress`` (``compress_images``, the same as
        the images-only floor's, plus ``compress_rest``) and ``write``, every file."""
        n = max(self.views, 1)
        images, rest = self.seconds["compress"], self.seconds["compress_rest"]
        return {
            "compress": 1e3 * (images + rest) / n,
            "compress_images": 1e3 * images / n,
            "compress_rest": 1e3 * rest / n,
            "write": 1e3 * self.seconds["write_store"] / n,
        }


def _stored_files(root: Path, object_id: str) -> list[tuple[str, bytes, tuple[int, bool] | None]]:
    """Every file of an object's output under the local store ``root`` (its annotation
    group, scene group and commit), in order: (key, bytes, None for a metadata document,
    else (chunks the file holds, whether it is a shard))."""
    out = []
    for prefix in (object_path(object_id), scene_path(object_id), commit_prefix(object_id)):
        for folder, dirs, names in os.walk(root / prefix):
            dirs.sort()
            for name in sorted(names):
                path = Path(folder, name)
                key = path.relative_to(root).as_posix()
                data = path.read_bytes()
                if name == "zarr.json":
                    out.append((key, data, None))
                    continue
                metadata = json.loads((root / key.split("/c/")[0] / "zarr.json").read_bytes())
                codec = metadata["codecs"][0]
                if codec["name"] != "sharding_indexed":
                    out.append((key, data, (1, False)))
                    continue
                outer = metadata["chunk_grid"]["configuration"]["chunk_shape"]
                inner = codec["configuration"]["chunk_shape"]
                n = int(np.prod([o // i for o, i in zip(outer, inner, strict=True)]))
                out.append((key, data, (n, True)))
    return out


def _chunks_of(data: bytes, sharding: tuple[int, bool], key: str) -> tuple[list[bytes], int]:
    """The blosc buffers a stored chunk file holds (each one's CRC32C cut off; a shard's
    chunks by its index) and how many of its bytes are not theirs (CRC32Cs, a shard's
    index)."""
    n, sharded = sharding
    if not sharded:
        return [data[:-4]], 4
    index = np.frombuffer(data[len(data) - 16 * n - 4 : -4], "<u8").reshape(n, 2)
    chunks = [data[int(at) : int(at) + int(size) - 4] for at, size in index.tolist()]
    if any(at == 2**64 - 1 for at, _ in index.tolist()):
        raise ValueError(f"{key}: a shard with an empty chunk (the writer makes none)")
    return chunks, len(data) - sum(len(c) for c in chunks)


def _decoded_input(blob: bytes, key: str) -> np.ndarray:
    """The bytes the blosc buffer ``blob`` was made from, as items of its shuffled size
    (what :func:`storage.chunks.compress` makes the same buffer of)."""
    typesize, nbytes = blob[3], struct.unpack_from("<I", blob, 4)[0]
    if typesize not in _ITEMS:
        raise ValueError(f"{key}: a chunk of {typesize}-byte items")
    raw = np.empty(nbytes, np.uint8)
    blosc.decompress(blob, raw)
    return raw.view(_ITEMS[typesize])


_ITEMS = {1: np.dtype("u1"), 2: np.dtype("<u2"), 4: np.dtype("<u4"), 8: np.dtype("<u8")}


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
