"""Milliseconds per 640x480 view: each depth renderer and the label projection, same run.

    python benchmarks/render_views.py [--objects 5] [--views 10]

Renders the same scenes and cameras with the embree renderer and with pybullet's
TinyRenderer on default-catalogue objects, one core, and prints medians and the ratio.
Targets: render + labels <= 15 ms per view; the fast renderer >= 4x TinyRenderer.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pybullet_data  # noqa: E402
import trimesh  # noqa: E402

from gpnet_datagen.render.cameras import sample_camera  # noqa: E402
from gpnet_datagen.render.depth import RayCastRenderer  # noqa: E402
from gpnet_datagen.render.labels import project_labels  # noqa: E402
from gpnet_datagen.render.tinyrenderer import TinyRenderer  # noqa: E402
from gpnet_datagen.render.world import RenderWorld  # noqa: E402
from gpnet_datagen.schemas import AnnotationConfig, CameraConfig, MeshError, RenderConfig  # noqa: E402
from gpnet_datagen.workers import annotate_object  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=5)
    parser.add_argument("--views", type=int, default=10, help="views per object")
    args = parser.parse_args()
    catalogue = sorted((Path(pybullet_data.getDataPath()) / "random_urdfs").glob("*/*.urdf"))
    render_config, cameras = RenderConfig(), CameraConfig()
    fast = RayCastRenderer()
    times: dict[str, list[float]] = {"fast": [], "tinyrenderer": [], "labels": []}
    rows = []
    rng = np.random.default_rng(0)
    with TinyRenderer(render_config.near, render_config.far) as tiny:
        done = 0
        for path in catalogue:
            if done == args.objects:
                break
            try:
                record = annotate_object(path, AnnotationConfig(), seed=0)
            except MeshError:
                continue
            done += 1
            mesh = trimesh.Trimesh(record.vertices, record.faces, process=False)
            for view in range(args.views):
                pose_index = view % len(record.stable_poses)
                pose = record.stable_poses.transforms[pose_index]
                scene = RenderWorld(mesh, pose, 0.0, render_config.table_size)
                camera = sample_camera(cameras, rng, pose[:2, 3], 0.0)
                for name, renderer in (("fast", fast), ("tinyrenderer", tiny)):
                    start = time.perf_counter()
                    depth, mask = renderer.render(scene, camera)
                    times[name].append(time.perf_counter() - start)
                start = time.perf_counter()
                labels, _ = project_labels(record, pose_index, camera, depth, mask, render_config)
                times["labels"].append(time.perf_counter() - start)
                rows.append(len(labels))
    median = {name: 1e3 * statistics.median(values) for name, values in times.items()}
    print(f"{len(times['fast'])} views of {args.objects} objects, {np.mean(rows):.1f} rows/view")
    for name, value in median.items():
        print(f"{name:<14}{value:8.2f} ms/view (median)")
    total = median["fast"] + median["labels"]
    print(f"fast render + labels {total:.2f} ms/view ({total / 15:.2f} x the 15 ms target)")
    print(f"TinyRenderer / fast: {median['tinyrenderer'] / median['fast']:.1f}x (target >= 4x)")


if __name__ == "__main__":
    main()
