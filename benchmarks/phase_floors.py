"""Render and validate + write against their floors, the annotation left out, run after run.

    python benchmarks/phase_floors.py [--objects 3] [--repeats 3] [--cpu] [--json FILE]

``datagen bench``'s own measurement (:func:`datagen.bench.bench_pipeline.views_and_write`
with its :class:`~datagen.bench.bench_pipeline.Floors`) of the first ``--objects``
default-catalogue objects at the paper's config, annotated once and then rendered, encoded
and written ``--repeats`` times, each time into a fresh store: each run's ms per view of
render and of validate + write, each floor's, and their ratios (SPEC §11: ≤ 1.5×). Validate
+ write is set against the store floor (``validate_write_x_floor``: blosc alone on every
chunk the phase stores, the same bytes, and the write of every file it stores, as many and
as large; the floor's bytes and files and the store's are given, to show they agree) and
against the images-only floor of before (``validate_write_x_image_floor``: the views' depth
steps and instance maps and their bytes' write, one file per image array). The annotation
phases, which these two phases do not depend on, are left out, so a repeat costs
seconds rather than minutes. ``--cpu``: every clock of the measurement reads this thread's
CPU time rather than the wall (``time.perf_counter`` is replaced in this process), so that
on a shared machine the time the process waits for a core stays out. Timings only.

An older tree can be measured by the same script, for a same-hour comparison (what this
package's ``views_and_write`` times, rebuilt here from the pieces every schema-5 version
has: ``iter_views`` with its clock and observer, ``EncodedViews``, ``write_object``)::

    mkdir -p /tmp/base/gpnet_datagen && git archive 2bd4f6a | tar -x -C /tmp/base/gpnet_datagen
    PYTHONPATH=/tmp/base python benchmarks/phase_floors.py --cpu
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--cpu", action="store_true", help="this thread's CPU time as the clock")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    if args.objects < 1 or args.repeats < 1:
        parser.error("--objects and --repeats must be at least 1")
    from gpnet_datagen.datagen.arguments import refuse_unwritable_json

    refuse_unwritable_json(parser, args.json)  # before any measurement
    if args.cpu:
        time.perf_counter = time.thread_time  # every clock below: the phases' and the floors'
    import cv2

    # OpenCV in this thread only, as a task on one CPU runs it (storage.allocator.
    # opencv_threads, in datagen bench's runs too; set here for an older tree as well): its
    # own threads did part of a view's checks where this thread's clock did not see them
    cv2.setNumThreads(1)

    import gpnet_datagen
    from gpnet_datagen.datagen.bench.bench import usable
    from gpnet_datagen.datagen.bench.bench_pipeline import Floors, bench_record
    from gpnet_datagen.render.depth import RayCastRenderer
    from gpnet_datagen.schemas.config import RunConfig
    from gpnet_datagen.storage.writer import create_store

    config = RunConfig()
    records = [bench_record(p, config, 0) for p in usable(args.objects)]
    renderer = RayCastRenderer()
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.repeats):
            floor = Floors(Path(tmp))
            store = create_store(Path(tmp) / f"run{k}.zarr", config, 0)
            totals = {"render": 0.0, "label_projection": 0.0, "validate_write": 0.0}
            views = 0
            for record in records:
                phases, n = _views_and_write(record, config, store, renderer, floor)
                views += n
                for name in totals:
                    totals[name] += phases[name]
            floors = floor.ms_per_view()
            ms = {name: 1e3 * v / views for name, v in totals.items()}
            image_floor = floors["compress"] + floors["write"]
            run = {
                "views": views,
                "ms_per_view": ms,
                "floors_ms_per_view": floors,
                "render_x_floor": ms["render"] / floors["render"],
                "validate_write_x_image_floor": ms["validate_write"] / image_floor,
            }
            if hasattr(floor, "store_ms_per_view"):  # an older tree has the images' floor only
                store_floor = floor.store_ms_per_view()
                run["store_floor_ms_per_view"] = store_floor
                run["validate_write_x_floor"] = ms["validate_write"] / (
                    store_floor["compress"] + store_floor["write"]
                )
                run |= floor.sizes | {"differing_chunks": floor.differing_chunks}
            runs.append(run)
            store_part = (
                f"{run['validate_write_x_floor']:.2f}x the store floor (blosc of every "
                f"chunk and the write of every file: {run['floor_files']} files, "
                f"{run['floor_bytes']} bytes; the store {run['store_files']} files, "
                f"{run['store_bytes']} bytes), "
                if "validate_write_x_floor" in run
                else ""
            )
            print(
                f"run {k + 1}: {views} views; render {ms['render']:.2f} ms "
                f"({run['render_x_floor']:.2f}x embree alone), validate + write "
                f"{ms['validate_write']:.2f} ms ({store_part}"
                f"{run['validate_write_x_image_floor']:.2f}x the images-only floor)"
            )
    figures = {
        "objects": args.objects,
        "clock": "cpu" if args.cpu else "wall",
        "package": str(Path(gpnet_datagen.__file__).parent),
        "runs": runs,
    }
    if args.json is not None:
        args.json.write_text(json.dumps(figures, indent=1) + "\n")


def _views_and_write(record, config, store, renderer, floor) -> tuple[dict[str, float], int]:
    """``datagen.bench.bench_pipeline.views_and_write`` of this tree (seed 0), from the pieces
    an older tree has too: the seconds of render, label projection and validate + write (the
    view records' checks, encoding each view as it comes less the clocked phases and the
    floors' own seconds, and ``write_object``), and the views."""
    from functools import partial

    from gpnet_datagen.render.views import iter_views
    from gpnet_datagen.storage.encoded_views import EncodedViews
    from gpnet_datagen.storage.writer import write_object

    clock: dict[str, float] = {}
    rendered = iter_views(
        record, config.cameras, config.render, 0, config.annotation.table.top_z,
        clock=clock, renderer=renderer, observe=partial(floor.measure, renderer),
    )  # fmt: skip
    clocked = ("render", "labels", "validate")
    start, measured = time.perf_counter(), floor.wall
    views = EncodedViews.of(record.object_id, rendered)
    consumed = time.perf_counter() - start - (floor.wall - measured)
    floor.flush()
    start = time.perf_counter()
    write_object(store, record, views)
    written = time.perf_counter() - start
    if hasattr(floor, "measure_store"):  # the store floor, after the write's clock
        floor.measure_store(store, record.object_id)
    encoding = max(consumed - sum(clock.get(k, 0.0) for k in clocked), 0.0)
    return {
        "render": clock["render"],
        "label_projection": clock["labels"],
        "validate_write": clock["validate"] + encoding + written,
    }, len(views)


if __name__ == "__main__":
    main()
