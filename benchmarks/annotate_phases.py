"""Per-phase time of ``annotate_object`` on default-catalogue objects, one core.

    python benchmarks/annotate_phases.py [--objects 50] [--json out.json]

Phases: prepare (read, repair, fuse, rescale), stable poses, sampling + ε (ray casts of all
candidates and Monte Carlo draws), collision (hinge frames, fcl against the object, table in
closed form, regions). Prints a table with medians and the total per object against the
SPEC target (median <= 1.5 s for 100 grasps and all stable poses).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pybullet_data  # noqa: E402

from gpnet_datagen.schemas import AnnotationConfig, MeshError  # noqa: E402
from gpnet_datagen.workers.annotate import hinge_free  # noqa: E402
from gpnet_datagen.workers.grasps.antipodal import sample_grasps  # noqa: E402
from gpnet_datagen.workers.grasps.hinge import free_regions  # noqa: E402
from gpnet_datagen.workers.mesh.mesh_io import load_source  # noqa: E402
from gpnet_datagen.workers.mesh.prepare import prepare_mesh  # noqa: E402
from gpnet_datagen.workers.mesh.stable_poses import stable_poses  # noqa: E402
from gpnet_datagen.workers.seeding import object_rng  # noqa: E402

PHASES = ("prepare", "stable_poses", "sampling_epsilon", "collision")


def time_object(path: Path, config: AnnotationConfig, seed: int) -> dict[str, float]:
    """Seconds per phase for one object, the same steps ``annotate_object`` runs."""
    t = [time.perf_counter()]
    raw = load_source(path, path.stem)
    prepared = prepare_mesh(raw, config.mesh, object_rng(seed, raw.checksum, "prepare"))
    t.append(time.perf_counter())
    poses, _ = stable_poses(prepared.mesh, config.stable_poses, config.table.top_z)
    t.append(time.perf_counter())
    rng = object_rng(seed, raw.checksum, "grasps")
    grasps = sample_grasps(prepared.mesh, config.sampling, config.force_closure, rng)
    t.append(time.perf_counter())
    free, _ = hinge_free(prepared.mesh, grasps.contacts, poses, config)
    free_regions(free, config.gripper.hinge_step_deg)
    t.append(time.perf_counter())
    times = dict(zip(PHASES, np.diff(t), strict=True))
    times["total"] = t[-1] - t[0]
    times["poses"] = len(poses)
    times["grasps"] = len(grasps.epsilon)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    catalogue = sorted((Path(pybullet_data.getDataPath()) / "random_urdfs").glob("*/*.urdf"))
    config = AnnotationConfig()
    rows, failed = [], []
    for path in catalogue[: args.objects]:
        try:
            rows.append(time_object(path, config, args.seed))
        except MeshError as err:
            failed.append(str(err))
    print(f"{len(rows)} objects timed, {len(failed)} rejected: {failed}")
    print(f"{'phase':<18}{'median s':>10}{'p90 s':>10}{'max s':>10}{'share':>8}")
    total = sum(r["total"] for r in rows)
    summary = {}
    for phase in (*PHASES, "total"):
        values = [r[phase] for r in rows]
        share = sum(values) / total
        summary[phase] = {
            "median_s": statistics.median(values),
            "p90_s": float(np.percentile(values, 90)),
            "max_s": max(values),
            "share": share,
        }
        s = summary[phase]
        print(
            f"{phase:<18}{s['median_s']:>10.3f}{s['p90_s']:>10.3f}{s['max_s']:>10.3f}{share:>8.1%}"
        )
    median_total = summary["total"]["median_s"]
    print(
        f"median grasps {statistics.median(r['grasps'] for r in rows):.0f}, "
        f"median poses {statistics.median(r['poses'] for r in rows):.0f}; "
        f"median total {median_total:.3f} s = {median_total / 1.5:.2f} x the 1.5 s target"
    )
    if args.json:
        args.json.write_text(json.dumps({"phases": summary, "rejected": failed}, indent=1))


if __name__ == "__main__":
    main()
