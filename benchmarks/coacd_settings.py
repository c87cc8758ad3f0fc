"""CoACD's settings against time, outward error and piece volume on scan-like meshes (SPEC §11):
what `collision.coacd_thresholds` and the fixed settings of `workers/grasps/collision.py` rest on.

    python benchmarks/coacd_settings.py [--meshes 6] [--json FILE]

Each setting changes one of CoACD's knobs from the pipeline's own (concavity threshold 0.03,
resolution 1000, 20 MCTS iterations, no preprocessing). For each, on each scan-like mesh of
``datagen bench`` (dense, closed, concave, dimpled; about 16,000 faces), prepared as the
pipeline prepares an object (rescaled to the gripper's width range): the seconds CoACD
took, the largest distance its pieces reach outside the surface (the pipeline's outward error,
at 2,000 surface points and as many inside the pieces), the pieces' summed hull volume over
the mesh's, and how many pieces. Seconds are of this process alone (CPU time), so a loaded
machine changes them less than wall time.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

from gpnet_datagen.datagen.bench.bench_scans import scan_meshes
from gpnet_datagen.schemas.config import RunConfig
from gpnet_datagen.workers.grasps.collision import piece_errors, spans_volume
from gpnet_datagen.workers.mesh.mesh_io import load_source
from gpnet_datagen.workers.mesh.prepare import prepare_mesh
from gpnet_datagen.workers.seeding import object_rng

PIPELINE = {
    "threshold": 0.03,
    "resolution": 1000,
    "mcts_iterations": 20,
    "mcts_nodes": 10,
    "mcts_max_depth": 2,
    "preprocess_mode": "off",
}
SETTINGS: dict[str, dict] = {
    "pipeline (0.03, res 1000, 20 MCTS, no preprocessing)": {},
    "threshold 0.05": {"threshold": 0.05},
    "threshold 0.015 (the finer pass)": {"threshold": 0.015},
    "resolution 500": {"resolution": 500},
    "resolution 2000": {"resolution": 2000},
    "MCTS 60 iterations": {"mcts_iterations": 60},
    "MCTS 150 iterations, 20 nodes, depth 3 (CoACD's defaults)": {
        "mcts_iterations": 150,
        "mcts_nodes": 20,
        "mcts_max_depth": 3,
    },
    "preprocessing on (resolution 50)": {"preprocess_mode": "on"},
}


def measure(mesh: trimesh.Trimesh, settings: dict, seed: int) -> dict:
    """One CoACD run of ``mesh`` with the pipeline's settings changed by ``settings``."""
    import coacd

    coacd.set_log_level("error")
    kwargs = {**PIPELINE, **settings}
    started = time.process_time()
    parts = coacd.run_coacd(
        coacd.Mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)), seed=seed, **kwargs
    )
    seconds = time.process_time() - started
    pieces = [np.asarray(v, np.float64) for v, _ in parts if spans_volume(np.asarray(v))]
    rng = np.random.default_rng(seed)
    errors = piece_errors(mesh, pieces, 2000, rng)
    volume = sum(trimesh.convex.convex_hull(p).volume for p in pieces) / mesh.volume
    return {
        "seconds": seconds,
        "outward_error_mm": 1000 * float(errors.max()),
        "volume_ratio": float(volume),
        "pieces": len(pieces),
    }


def prepared(path: Path) -> trimesh.Trimesh:
    """The body the pipeline decomposes: the mesh at ``path`` prepared as an object is
    (repaired, fused, rescaled to the gripper's width range, canonical order)."""
    config = RunConfig().annotation
    raw = load_source(path, path.stem)
    return prepare_mesh(raw, config.mesh, object_rng(0, raw.checksum, "prepare")).mesh


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--meshes", type=int, default=6, help="scan-like meshes (at most 6)")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    figures: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        paths = scan_meshes(Path(tmp), args.meshes)
        meshes = {p.stem: prepared(p) for p in paths}
        for name, settings in SETTINGS.items():
            rows = {stem: measure(mesh, settings, 0) for stem, mesh in meshes.items()}
            figures[name] = rows
            worst = max(r["outward_error_mm"] for r in rows.values())
            least = min(r["volume_ratio"] for r in rows.values())
            seconds = sum(r["seconds"] for r in rows.values()) / len(rows)
            print(
                f"{name:<58} {seconds:6.2f} s/mesh  worst error {worst:5.2f} mm  "
                f"least volume {least:5.2f}  "
                + " ".join(f"{s}:{r['outward_error_mm']:.1f}mm/{r['seconds']:.1f}s"
                           for s, r in rows.items()),
                flush=True,
            )  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
