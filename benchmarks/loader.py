"""Loader throughput (views/s, one process) and bytes per view on a store made here.

    python benchmarks/loader.py [--objects 4] [--reads 500]

Writes a store of default-catalogue objects (full views per pose, 5 poses at most) to a
temporary folder, then reads views in random order: ``ds[i]`` and ``ds.dense_targets(i)``,
and zarr's own generic read path for the same chunks as the baseline.
Target: >= 300 views/s with dense targets on one core; <= 250 kB per view.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pybullet_data  # noqa: E402

from gpnet_datagen.render import render_views  # noqa: E402
from gpnet_datagen.schemas import MeshError  # noqa: E402
from gpnet_datagen.schemas.config import RunConfig  # noqa: E402
from gpnet_datagen.storage.info import store_info  # noqa: E402
from gpnet_datagen.storage.reader import open_dataset  # noqa: E402
from gpnet_datagen.storage.writer import create_store, write_object  # noqa: E402
from gpnet_datagen.workers import annotate_object  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=4)
    parser.add_argument("--reads", type=int, default=500)
    args = parser.parse_args()
    config = RunConfig.model_validate({"annotation": {"stable_poses": {"max_poses": 5}}})
    catalogue = sorted((Path(pybullet_data.getDataPath()) / "random_urdfs").glob("*/*.urdf"))
    with tempfile.TemporaryDirectory() as folder:
        url = Path(folder) / "bench.zarr"
        store = create_store(url, config, 0)
        written = 0
        for path in catalogue:
            if written == args.objects:
                break
            try:
                record = annotate_object(path, config.annotation, 0)
            except MeshError:
                continue
            views = render_views(record, config.cameras, config.render, 0, 0.0)
            write_object(store, record, views)
            written += 1
        ds = open_dataset(url)
        order = np.random.default_rng(0).integers(0, len(ds), args.reads)
        rates = {}
        for name, read in (
            ("ds[i]", lambda i: ds[i]),
            ("dense_targets(i)", ds.dense_targets),
            ("zarr generic (images+rows)", lambda i: _zarr_baseline(ds, i)),
        ):
            start = time.perf_counter()
            for i in order:
                read(int(i))
            rates[name] = args.reads / (time.perf_counter() - start)
        info = store_info(url)
    print(
        f"{info['views']} views of {info['objects_ok']} objects; "
        f"{info['bytes_per_view'] / 1e3:.1f} kB per view (target <= 250)"
    )
    for name, rate in rates.items():
        print(f"{name:<32}{rate:8.0f} views/s")
    print(
        f"dense targets: {rates['dense_targets(i)'] / 300:.2f} x the 300 views/s target; "
        f"direct chunk reads {rates['ds[i]'] / rates['zarr generic (images+rows)']:.1f}x "
        "zarr's generic path"
    )


def _zarr_baseline(ds, i: int) -> None:
    """The same reads through zarr's own ``Array.__getitem__`` (arrays already open)."""
    k, j = ds._group_of(i)
    handle = ds._handle(ds._groups[k][0])
    a, b = int(handle.offsets[j]), int(handle.offsets[j + 1])
    handle._images.array[j]
    handle._ints.array[a:b]
    handle._floats.array[a:b]


if __name__ == "__main__":
    main()
