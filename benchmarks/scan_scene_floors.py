"""How fast the scan scenes could be: their two fixed costs beside the whole, in one run.

    python benchmarks/scan_scene_floors.py [--scenes 10] [--repeats 3] [--json FILE]
        [--what-if-drop-seconds S] [--what-if-rolling-friction R]

``benchmarks/scan_scenes.py``'s measurement (the seven scan-like meshes annotated once,
their CPU counted, then ``--scenes`` scenes of the paper's config, arranged and piled, a cold
collision cache), with a thread-CPU clock around two calls the SPEC fixes the count of:

- ``pybullet.stepSimulation`` in the scenes' settles: SPEC §9's steps (dt 1/240 s, 150 solver
  iterations, until every object rests or 2 s), on the bodies of §11a (proven hulls);
- the embree ray casts of the scenes' views: one robust ray a pixel of each object's projected
  hull (SPEC §11: robust rays stay), the floor ``datagen bench`` holds the render to.

The annotation (SPEC §1-§5, every object once) is counted whole. ``bound`` is the scene
views per core-second the run would give if everything else (placement, the certificate,
grasp flags, the ray set-up, labels, validation, the write) took no time at all: an upper
bound on what any speed-up of the rest can reach with the annotation as it is; and, at 25
scene views per core-second, the CPU left for the annotation and everything else once the
steps and the rays are paid (``budget_at_25_cpu_seconds``), beside what they take now.

Two what-ifs, neither the SPEC's, measure what a change of its physics would give (the
figures then are not the product's): ``--what-if-drop-seconds`` caps the settle after each
drop of a pile at S seconds, as the authors' simulation does (``wait_for_objects_to_rest(
timeout=1.0)`` after each drop, src/experiments/simulation.py line 103 of
AuCoRoboticsMU/GP-net at ca494e8; the final settle keeps 2 s); ``--what-if-rolling-friction``
gives every body pybullet's rolling and spinning friction R (a lever arm in metres), which
nothing in SPEC §9 sets. Timings only.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")


TARGET = 25.0  # issue 46's scene views per core-second, the annotation counted


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=10, help="scenes to compose")
    parser.add_argument("--repeats", type=int, default=3, help="runs, each from a cold cache")
    parser.add_argument("--json", type=Path, default=None, help="write the figures here")
    parser.add_argument("--what-if-drop-seconds", type=float, default=None, metavar="S")
    parser.add_argument("--what-if-rolling-friction", type=float, default=None, metavar="R")
    args = parser.parse_args()
    if args.scenes < 1 or args.repeats < 1:
        parser.error("--scenes and --repeats must be at least 1")
    if args.what_if_drop_seconds is not None and not args.what_if_drop_seconds > 0:
        parser.error("--what-if-drop-seconds must be above 0")
    if args.what_if_rolling_friction is not None and not args.what_if_rolling_friction >= 0:
        parser.error("--what-if-rolling-friction must be at least 0")
    from gpnet_datagen.datagen.arguments import refuse_unwritable_json

    refuse_unwritable_json(parser, args.json)  # before any measurement
    import cv2
    import pybullet

    cv2.setNumThreads(1)

    import gpnet_datagen.datagen.bench.bench_scenes as bench_scenes
    from gpnet_datagen.datagen.bench.bench_scans import SCAN_COUNT, scan_meshes
    from gpnet_datagen.datagen.bench.clocks import clocked
    from gpnet_datagen.render.raycaster import DepthCaster
    from gpnet_datagen.schemas.config import RunConfig

    spent = {"steps": 0.0, "rays": 0.0}
    counted = {"steps": 0}

    pybullet.stepSimulation = clocked(pybullet.stepSimulation, spent, "steps", counted)
    DepthCaster.hits = clocked(DepthCaster.hits, spent, "rays")
    DepthCaster.distances = clocked(DepthCaster.distances, spent, "rays")
    keep_usable = bench_scenes.Annotations.keep_usable
    in_annotation = {}

    def annotated(self):  # the annotation's own settles are in its CPU, not the scenes'
        before = dict(spent), dict(counted)
        try:
            return keep_usable(self)
        finally:
            in_annotation["steps"] = spent["steps"] - before[0]["steps"]
            in_annotation["count"] = counted["steps"] - before[1]["steps"]

    bench_scenes.Annotations.keep_usable = annotated
    if args.what_if_rolling_friction is not None:
        _with_rolling_friction(pybullet, args.what_if_rolling_friction)
    if args.what_if_drop_seconds is not None:
        _with_drop_settle(args.what_if_drop_seconds)
    runs = []
    for k in range(args.repeats):
        spent.update(steps=0.0, rays=0.0)
        counted.update(steps=0)
        with tempfile.TemporaryDirectory(prefix="scan-floors-") as name:
            folder = Path(name)
            paths = scan_meshes(folder, SCAN_COUNT)
            out = bench_scenes.scan_scene_bench(paths, RunConfig(), folder, args.scenes)
        views = out["views"]
        whole = views / out["views_per_core_second"]  # CPU-s, the annotation counted
        annotation = out["annotate_seconds_per_object"] * len(paths)
        steps = spent["steps"] - in_annotation["steps"]
        fixed = annotation + steps + spent["rays"]
        run = {
            "views": views,
            "cpu_seconds": whole,
            "annotation_cpu_seconds": annotation,
            "scene_steps": counted["steps"] - in_annotation["count"],
            "scene_steps_cpu_seconds": steps,
            "ray_cast_cpu_seconds": spent["rays"],
            "everything_else_cpu_seconds": whole - fixed,
            "views_per_core_second": out["views_per_core_second"],
            "bodies": out["bodies"],
            "decompositions": out["objects_decomposed"],
            "decompose_cpu_seconds": out["decompose_cpu_seconds"],
            "bound_views_per_core_second": views / fixed,
            # at the 25 scene views per core-second: what is left for the annotation
            # and everything else once the SPEC's steps and rays are paid, against their now
            "budget_at_25_cpu_seconds": views / TARGET - steps - spent["rays"],
            "annotation_and_else_cpu_seconds": whole - steps - spent["rays"],
        }
        runs.append(run)
        print(
            f"run {k + 1}: {views} views in {whole:.2f} CPU-s = "
            f"{run['views_per_core_second']:.1f} scene views per core-second; annotation "
            f"{annotation:.2f} s, {run['scene_steps']} Bullet steps {steps:.2f} s, embree "
            f"{spent['rays']:.2f} s, everything else {run['everything_else_cpu_seconds']:.2f} "
            f"s; bound with everything else free: {run['bound_views_per_core_second']:.1f}; at 25 "
            f"the annotation and everything else would have "
            f"{run['budget_at_25_cpu_seconds']:.2f} s, against "
            f"{run['annotation_and_else_cpu_seconds']:.2f} s now"
        )
    if args.json is not None:
        figures = {
            "scenes": args.scenes,
            "clock": "thread CPU",
            "runs": runs,
            "what_if": {
                "drop_seconds": args.what_if_drop_seconds,
                "rolling_friction": args.what_if_rolling_friction,
            },
            "command": "python benchmarks/scan_scene_floors.py "
            + " ".join(sys.argv[1:]).replace(f"--json {args.json}", "").strip(),
        }
        args.json.write_text(json.dumps(figures, indent=1) + "\n")


def _with_rolling_friction(pybullet, friction: float) -> None:
    """Every body given a friction (changeDynamics with lateralFriction) also gets rolling
    and spinning friction ``friction``."""
    change = pybullet.changeDynamics

    def changed(*a, **k):
        if "lateralFriction" in k:
            k.setdefault("rollingFriction", friction)
            k.setdefault("spinningFriction", friction)
        return change(*a, **k)

    pybullet.changeDynamics = changed


def _with_drop_settle(seconds: float) -> None:
    """A pile's settle after each drop capped at ``seconds`` (the final settle as it is):
    the drops' ``_settle`` is given a config with that cap."""
    import gpnet_datagen.workers.scenes.scene_settle as scene_settle

    settle, pile = scene_settle._settle, scene_settle.pile
    dropping = {"now": False}

    def capped(world, bodies, config):
        if dropping["now"]:
            config = config.model_copy(update={"max_settle_seconds": seconds})
        return settle(world, bodies, config)

    def walls_removed(world, *a, **k):  # the final settle and after: the SPEC's cap
        dropping["now"] = False
        return remove(world, *a, **k)

    def piled(*a, **k):
        dropping["now"] = True
        try:
            return pile(*a, **k)
        finally:
            dropping["now"] = False

    remove = scene_settle._settle_and_remove
    scene_settle._settle = capped
    scene_settle._settle_and_remove = walls_removed
    import gpnet_datagen.workers.scenes.compose as compose

    compose.pile = piled


if __name__ == "__main__":
    main()
