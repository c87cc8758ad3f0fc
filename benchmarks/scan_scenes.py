"""Scenes of the scan-like meshes (SPEC §11a): scene views per core-second with every object's
annotation counted and no collision cache, and how many objects needed their exact pieces.

    python benchmarks/scan_scenes.py [--scenes 10] [--json FILE]

The part of ``datagen bench``'s scan-like stratum that composes scenes, alone: the seven
scan-like meshes of ``datagen bench`` (bunny, cup, duck, dimpled sphere, plate, teddy, bowl;
about 16,000 faces each) annotated once (the exact pieces deferred, as a run's task does), then
``--scenes`` scenes of the paper's config, arranged and piled ("mixed"), each through
``build_scene``, ``render_scene_views`` and ``write_scene``. Each object settles as its
convex hull; one that carries another on its hull's bridge is held as its exact mesh, and a
draw where one rests on its own hull's bridge is placed again (``scenes.hull_redraws``) before
its CoACD pieces are made, here through a new (cold) cache, their CPU counted in the scenes'.
Every scene is put through ``datagen validate``'s sink check (the meshes' triangles against the
support and each other). Seconds are this process's CPU time.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from gpnet_datagen.datagen.bench.bench_scans import SCAN_COUNT, scan_meshes
from gpnet_datagen.datagen.bench.bench_scenes import scan_scene_bench
from gpnet_datagen.schemas.config import RunConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=10, help="scenes to compose")
    parser.add_argument("--json", type=Path, help="write the figures here")
    args = parser.parse_args()
    if args.scenes < 1:
        parser.error("--scenes must be at least 1")
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="scan-scenes-") as name:
        folder = Path(name)
        paths = scan_meshes(folder, SCAN_COUNT)
        figures = scan_scene_bench(paths, RunConfig(), folder, args.scenes)
    figures |= {
        "meshes": [p.stem for p in paths],
        "wall_seconds": time.perf_counter() - started,
        "command": f"python benchmarks/scan_scenes.py --scenes {args.scenes}",
    }
    print(
        f"{figures['scenes']} scenes ({figures['modes']}), {figures['views']} views: "
        f"{figures['views_per_core_second']:.1f} scene views per core-second with annotation "
        f"({figures['views_per_core_second_warm_cache']:.1f} with a warm collision cache: "
        f"{figures['objects_decomposed']} decompositions, "
        f"{figures['decompose_cpu_seconds']:.0f} CPU-s); "
        f"{figures['hull_redraws']} of {figures['redraws']} redraws by the hull rule; "
        f"bodies {figures['bodies']} ({figures['pieces_share']:.1%} pieces); worst contact "
        f"{figures['contact_error_max_mm']:.2f} mm; refused {figures['refused'] or 'none'}; "
        f"scenes failing the sink check {figures['sunk_scenes']}"
    )
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2, default=float) + "\n")


if __name__ == "__main__":
    main()
