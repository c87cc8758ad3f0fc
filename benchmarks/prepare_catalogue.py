"""Prepare every object of the embedded catalogue and count what comes out, with reasons.

    python benchmarks/prepare_catalogue.py [--json out.json]

The rejects found here are the ones listed in ``tests/data/random_urdfs_rejects.json``.
"""

from __future__ import annotations

import argparse
import collections
import json
import statistics
import time
from pathlib import Path

import numpy as np
import pybullet_data

from gpnet_datagen.schemas import MeshConfig, MeshError
from gpnet_datagen.workers.mesh.mesh_io import load_source
from gpnet_datagen.workers.mesh.prepare import prepare_mesh


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    catalogue = sorted((Path(pybullet_data.getDataPath()) / "random_urdfs").glob("*/*.urdf"))
    config = MeshConfig()
    counts: collections.Counter[str] = collections.Counter()
    rejects: dict[str, str] = {}
    seconds = []
    for path in catalogue:
        start = time.perf_counter()
        try:
            prepared = prepare_mesh(load_source(path, path.stem), config, np.random.default_rng(0))
            if not prepared.mesh.is_watertight:
                counts["BROKEN"] += 1
            elif prepared.mesh.body_count == 1:
                counts["single watertight body"] += 1
            else:  # shells within mesh.shell_gap of each other: one rigid object
                counts["rigid object of nearby shells"] += 1
        except MeshError as err:
            counts[str(err.reason)] += 1
            rejects[path.stem] = str(err.reason)
            print(err)
        seconds.append(time.perf_counter() - start)
    print(f"{len(catalogue)} objects: {dict(counts)}")
    print(f"seconds per object: median {statistics.median(seconds):.3f}, max {max(seconds):.3f}")
    if args.json:
        args.json.write_text(json.dumps({"counts": counts, "rejects": rejects}, indent=1))


if __name__ == "__main__":
    main()
