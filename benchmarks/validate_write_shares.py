"""Where validate + write spends its time above its floor, share by share.

    python benchmarks/validate_write_shares.py [--objects 3] [--repeats 3] [--json FILE]

``benchmarks/phase_floors.py --cpu``'s measurement (the first ``--objects`` default-catalogue
objects, annotated once, then rendered, encoded and written ``--repeats`` times, the floors
measured on the same views), with a clock around each named piece of the phase: the view
record's build (and in it the depth's bounds, the check that an object pixel has a depth,
the small matrices' checks), the depth's conversion to steps, the image chunks' encoding
(blosc and its CRC32C), the CRC32C of the stored chunks (the commit's digest), and
``write_object``. Every clock reads this thread's CPU time, OpenCV on this thread only. A
piece's clock costs about a microsecond a call, inside the phase; "the rest" is the phase
less the pieces above it (the view loop, the label rows kept, the generator's own work
between clocks). Timings only.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
import types
from functools import partial
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")


def main() -> None:
    from gpnet_datagen.datagen.arguments import shares_arguments

    args = shares_arguments(__doc__.splitlines()[0])  # a bad one refused before any measurement
    time.perf_counter = time.thread_time  # every clock below: the phases', the floors', ours
    import cv2
    import google_crc32c

    from gpnet_datagen.storage.allocator import keep_freed_memory, opencv_threads

    # as a task runs: freed memory kept for the next view, OpenCV on this thread only
    keep_freed_memory()
    opencv_threads(1)

    import gpnet_datagen.render.views as render_views
    import gpnet_datagen.schemas.views as schema_views
    import gpnet_datagen.storage.encoded_views as encoded
    from gpnet_datagen.datagen.bench.bench import usable
    from gpnet_datagen.datagen.bench.bench_pipeline import Floors, bench_record
    from gpnet_datagen.datagen.bench.clocks import clocked as clock_calls
    from gpnet_datagen.render.depth import RayCastRenderer
    from gpnet_datagen.schemas.config import RunConfig
    from gpnet_datagen.storage.writer import create_store, write_object

    shares: dict[str, float] = {}

    def clocked(function, name):
        return clock_calls(function, shares, name)

    # each piece where the phase looks it up (module globals), the floors' own untouched
    render_views.ViewRecord = clocked(render_views.ViewRecord, "view record (all its checks)")
    schema_views._depth_bounds = clocked(schema_views._depth_bounds, "  depth bounds")
    schema_views.cv2 = types.SimpleNamespace(
        minMaxLoc=clocked(cv2.minMaxLoc, "  object pixels' depth (masked reduction)")
    )
    schema_views.check_rigid_transforms = clocked(
        schema_views.check_rigid_transforms, "  camera pose rigid"
    )
    encoded.encode_depth = clocked(encoded.encode_depth, "depth to steps")
    encoded.encode_chunk = clocked(encoded.encode_chunk, "image chunks (blosc + CRC32C)")
    encoded.google_crc32c = types.SimpleNamespace(
        extend=clocked(google_crc32c.extend, "CRC32C of the stored chunks (commit digest)")
    )
    config = RunConfig()
    records = [bench_record(p, config, 0) for p in usable(args.objects)]
    renderer = RayCastRenderer()
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.repeats):
            floor = Floors(Path(tmp))
            store = create_store(Path(tmp) / f"run{k}.zarr", config, 0)
            shares.clear()
            clock: dict[str, float] = {}
            views, encoding, written = 0, 0.0, 0.0
            for record in records:
                rendered = render_views.iter_views(
                    record, config.cameras, config.render, 0, config.annotation.table.top_z,
                    clock=clock, renderer=renderer, observe=partial(floor.measure, renderer),
                )  # fmt: skip
                before = sum(clock.get(n, 0.0) for n in ("render", "labels", "validate"))
                start, measured = time.thread_time(), floor.wall
                group = encoded.EncodedViews.of(record.object_id, rendered)
                consumed = time.thread_time() - start - (floor.wall - measured)
                after = sum(clock.get(n, 0.0) for n in ("render", "labels", "validate"))
                encoding += consumed - (after - before)
                floor.flush()
                start = time.thread_time()
                write_object(store, record, group)
                written += time.thread_time() - start
                floor.measure_store(store, record.object_id)  # outside the write's clock
                views += len(group)
            floors, store_floor = floor.ms_per_view(), floor.store_ms_per_view()
            phase = 1e3 * (clock["validate"] + encoding + written) / views
            bound = store_floor["compress"] + store_floor["write"]
            images = floors["compress"] + floors["write"]
            print(
                f"run {k + 1}: {views} views; validate + write {phase:.3f} ms a view, its floor "
                f"{bound:.3f} (blosc of every chunk {store_floor['compress']:.3f}, write of "
                f"every file {store_floor['write']:.3f}): {phase / bound:.2f}x; the images-only "
                f"floor {images:.3f} (blosc {floors['compress']:.3f}, write "
                f"{floors['write']:.3f}): {phase / images:.2f}x"
            )
            shares["write_object"] = written
            ms = {name: 1e3 * shares.get(name, 0.0) / views for name in ORDER[:-1]}
            ms["the rest"] = phase - sum(v for n, v in ms.items() if not n.startswith("  "))
            for name, value in ms.items():
                print(f"    {name:45s} {value:.3f} ms a view")
            runs.append(
                {"views": views, "ms_per_view": phase, "floors_ms_per_view": floors}
                | {"store_floor_ms_per_view": store_floor, "x_floor": phase / bound}
                | {"x_image_floor": phase / images, "shares_ms_per_view": ms}
            )
    if args.json is not None:
        figures = {"objects": args.objects, "clock": "cpu", "runs": runs}
        args.json.write_text(json.dumps(figures, indent=1) + "\n")


ORDER = (
    "view record (all its checks)",
    "  depth bounds",
    "  object pixels' depth (masked reduction)",
    "  camera pose rigid",
    "depth to steps",
    "image chunks (blosc + CRC32C)",
    "CRC32C of the stored chunks (commit digest)",
    "write_object",
    "the rest",
)

if __name__ == "__main__":
    main()
