"""One Ray worker with one CPU against two workers with one CPU each, on the same objects.

    python -m benchmarks.scaling [--objects 12] [--json FILE]

What ``datagen bench`` measures (:func:`datagen.bench.bench_scaling.scaling`), alone: the bench's
small per-object config (2 poses, 50 grasps, 5 views a pose), ``--objects`` default-catalogue
objects after the bench's own end-to-end ones, each worker a Ray actor held to a core of its
own (Linux); the wall seconds of each run, the efficiency (one / two) / 2 and each worker's
peak RSS. Timings only, never a pass condition.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

from gpnet_datagen.datagen.bench.bench import usable
from gpnet_datagen.datagen.bench.bench_scaling import scaling
from gpnet_datagen.schemas.config import RunConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=12)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    if args.objects < 2:
        parser.error("--objects must be at least 2")
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    mini = RunConfig.model_validate(
        {
            "annotation": {"stable_poses": {"max_poses": 2}, "sampling": {"target_grasps": 50}},
            "cameras": {"views_per_pose": 5},
        }
    )
    paper = RunConfig.model_validate({"annotation": {"stable_poses": {"max_poses": 4}}})
    with tempfile.TemporaryDirectory() as tmp:
        paths = usable(args.objects, skip=3)
        found = scaling(paths, mini, Path(tmp), usable(1), paper)
    figures = {
        "objects": len(paths),
        "one_worker_one_cpu_s": found.one_s,
        "two_workers_one_cpu_each_s": found.two_s,
        "efficiency": found.efficiency,
        "pinned_to_cores": found.pinned,
        "one_worker_peak_rss_mb": found.one_worker_mb,
        "two_workers_peak_rss_mb": list(found.two_workers_mb),
        "paper_object_worker_peak_rss_mb": found.paper_peak_mb,
    }
    print(json.dumps(figures, indent=1))
    if args.json is not None:
        args.json.write_text(json.dumps(figures, indent=1) + "\n")


if __name__ == "__main__":
    main()
