"""Where render spends its time above its floor (embree alone on the same rays), share by share.

    python benchmarks/render_shares.py [--objects 3] [--repeats 3] [--json FILE]

The first ``--objects`` default-catalogue objects at the paper's config, annotated once, then
their views rendered ``--repeats`` times as ``datagen bench`` renders them
(:func:`render.views.iter_views` with its clock, one :class:`render.depth.RayCastRenderer`),
with a thread-CPU clock (:func:`datagen.bench.clocks.clocked`) around each named piece of the
render: the camera's draw, the table's closed-form depth, the rays' set-up (the objects'
outlines, their pixels, each ray's origin and direction) and embree's cast inside the render;
"the rest" is the render less those (the merge of the hits into the depth and instance
images, the arrays' allocation). The floor ``datagen bench`` holds the render to is embree
cast again on the same rays right after the render (its observer): ``embree again``, beside
the render's own cast, says how much a warm cache helps the floor. As a task runs: freed
memory kept for the next view (:func:`storage.allocator.keep_freed_memory`), OpenCV on this thread
only. Timings only.
"""

from __future__ import annotations

import json
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")


def main() -> None:
    from gpnet_datagen.datagen.arguments import shares_arguments

    args = shares_arguments(__doc__.splitlines()[0])  # a bad one refused before any measurement
    from gpnet_datagen.storage.allocator import keep_freed_memory, opencv_threads

    # as a task runs: freed memory kept for the next view, OpenCV on this thread only
    keep_freed_memory()
    opencv_threads(1)

    import gpnet_datagen.render.depth as depth
    import gpnet_datagen.render.views as views
    from gpnet_datagen.datagen.bench.bench import usable
    from gpnet_datagen.datagen.bench.bench_pipeline import bench_record
    from gpnet_datagen.datagen.bench.clocks import clocked
    from gpnet_datagen.render.raycaster import DepthCaster
    from gpnet_datagen.schemas.config import RunConfig

    shares: dict[str, float] = {}
    cast, set_up = DepthCaster.distances, depth.views_rays
    # each piece where the render looks it up (module globals, the class's method)
    depth._table_depths = clocked(depth._table_depths, shares, "table depth (closed form)")
    depth.views_rays = clocked(depth.views_rays, shares, "rays' set-up")  # a batch's, at once
    DepthCaster.distances = clocked(cast, shares, "embree inside the render")
    draw = views.sample_camera
    views.sample_camera = clocked(draw, shares, "camera draws")

    def again(renderer, world, camera, _depth, _instance) -> None:  # the bench's floor
        rays = set_up(world, [camera], renderer._groups(world))[0]  # unclocked: the render's
        if rays is not None:
            start = time.thread_time()
            cast(renderer.caster(world.mesh), rays[1], rays[2])
            shares["embree again"] = shares.get("embree again", 0.0) + time.thread_time() - start

    config = RunConfig()
    records = [bench_record(p, config, 0) for p in usable(args.objects)]
    runs = []
    for k in range(args.repeats):
        renderer = depth.RayCastRenderer()
        shares.clear()
        clock: dict[str, float] = {}
        count = 0
        for record in records:
            for _ in views.iter_views(
                record, config.cameras, config.render, 0, config.annotation.table.top_z,
                clock=clock, renderer=renderer,
                observe=lambda *a, r=renderer: again(r, *a),
            ):  # fmt: skip
                count += 1
        ms = {name: 1e3 * value / count for name, value in shares.items()}
        render = 1e3 * clock["render"] / count
        inside = ms["embree inside the render"]
        pieces = ("camera draws", "table depth (closed form)", "rays' set-up", inside)
        rest = render - sum(ms[p] if isinstance(p, str) else p for p in pieces)
        run = {
            "views": count,
            "render_ms_per_view": render,
            "shares_ms_per_view": ms | {"the rest (merge, allocation)": rest},
            "x_floor": render / ms["embree again"],
            "x_own_cast": render / inside,
        }
        runs.append(run)
        print(
            f"run {k + 1}: {count} views; render {render:.3f} ms a view, "
            f"{run['x_floor']:.3f}x embree again (the floor), {run['x_own_cast']:.3f}x its own cast"
        )
        for name, value in run["shares_ms_per_view"].items():
            print(f"    {name:32s} {value:.3f} ms a view")
    if args.json is not None:
        figures = {"objects": args.objects, "clock": "thread CPU", "runs": runs}
        figures["command"] = (
            f"python benchmarks/render_shares.py --objects {args.objects} --repeats {args.repeats}"
        )
        args.json.write_text(json.dumps(figures, indent=1) + "\n")


if __name__ == "__main__":
    main()
