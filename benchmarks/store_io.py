"""Write time per object (a local disk and moto's S3 server on loopback) and the loader's
views per second, on the objects of an existing store, in this version's layout.

    python -m benchmarks.store_io STORE [--reads 400] [--repeats 3] [--json FILE]

Reads every committed object of STORE back (its annotation and its views, as the loader
gives them), then writes each again with ``write_object``, ``--repeats`` times, into a fresh
local store and into a fresh store on moto's S3 server (skipped where moto is not
installed), and reports the median wall and CPU seconds per object (the encoding of its
views included; the encoding alone too, as CPU ms a view, the least of at least 5 passes).
Then ``--reads`` views of the new local store in a seeded random order through ``ds[i]``,
``--repeats`` times, as views per wall and per CPU second (CPU time is
the fairer figure on a shared machine; moto's server threads count as this process's), the
same for a quarter as many views of the S3 store, twice (each of a view's range reads an
HTTP request), and the keys per object (benchmarks/store_keys.py).
Timings only, never a pass condition.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from gpnet_datagen.storage.reader import open_dataset  # noqa: E402
from gpnet_datagen.storage.records import object_record, view_record  # noqa: E402
from gpnet_datagen.storage.store import read  # noqa: E402
from gpnet_datagen.storage.writer import create_store, read_manifest, write_object  # noqa: E402


def objects_of(url: str) -> list[tuple[Any, list[Any]]]:
    """(annotation, views) of every committed object of ``url``."""
    ds = open_dataset(url)
    out = []
    for commit in ds.objects:
        record = object_record(ds.object_group(commit.id))
        dropped = read(ds.scene_group(commit.id), "views/depth_rule_dropped")
        views = []
        for j, i in enumerate(ds.object_views(commit.id)):
            steps, instance, intrinsics, pose, rows = ds.stored_view(i)
            sample = ds[i]
            view = view_record(
                commit.id,
                sample.pose_index,
                sample.view_index,
                steps,
                instance,
                intrinsics,
                pose,
                rows,
            )
            views.append(
                view.model_copy(
                    update={
                        "scene_index": sample.pose_index,
                        "depth_rule_dropped": int(dropped[j]),
                    }
                )
            )
        out.append((record, views))
    return out


def write_seconds(
    url: str, objects: list[tuple[Any, list[Any]]], source: str, **options: Any
) -> list[tuple[float, float]]:
    """(wall, CPU) seconds of each object's ``write_object`` into a new store at ``url``
    (CPU: this process's, moto's server threads included where it serves the store)."""
    manifest = read_manifest(open_dataset(source).store)
    assert manifest is not None
    store = create_store(url, manifest.config, manifest.seed, **options)
    out = []
    for record, views in objects:
        start, cpu = time.perf_counter(), time.process_time()
        write_object(store, record, views)
        out.append((time.perf_counter() - start, time.process_time() - cpu))
    return out


def encode_ms(objects: list[tuple[Any, list[Any]]], repeats: int) -> float:
    """The least, over ``repeats``, of this thread's CPU ms per view to encode every object's
    views (``EncodedViews``: the depth's steps, the image chunks' blosc and CRC32C, nothing
    written), the part of a write that is the same work in any layout."""
    from gpnet_datagen.storage.encoded_views import EncodedViews

    views = sum(len(v) for _, v in objects)
    best = float("inf")
    for _ in range(repeats):
        start = time.thread_time()
        for record, rendered in objects:
            EncodedViews.of(record.object_id, rendered)
        best = min(best, (time.thread_time() - start) * 1e3 / max(views, 1))
    return best


def loader_rate(url: str, reads: int, **options: Any) -> tuple[float, float]:
    """Views per wall second and per CPU second of ``ds[i]`` in a seeded random order, the
    groups' opening included (``options``: the store's, an S3 endpoint's)."""
    ds = open_dataset(url, **options)
    order = np.random.default_rng(0).integers(0, len(ds), reads)
    start, cpu = time.perf_counter(), time.process_time()
    for i in order:
        ds[int(i)]
    return reads / (time.perf_counter() - start), reads / (time.process_time() - cpu)


def medians(runs: list[list[tuple[float, float]]]) -> tuple[float, float]:
    """The median over runs of each run's median (wall, CPU) seconds per object."""
    wall = statistics.median(statistics.median(w for w, _ in run) for run in runs)
    cpu = statistics.median(statistics.median(c for _, c in run) for run in runs)
    return wall, cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("store")
    parser.add_argument("--reads", type=int, default=400)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    try:
        from benchmarks.store_keys import count_keys
    except ImportError:  # a version before storage.info.task_keys (the schema 4 baseline)
        count_keys = None

    objects = objects_of(args.store)
    views = sum(len(v) for _, v in objects)
    found: dict[str, Any] = {"objects": len(objects), "views": views}
    found["encode_cpu_ms_per_view"] = encode_ms(objects, max(args.repeats, 5))
    with tempfile.TemporaryDirectory() as folder:
        local = [
            write_seconds(f"{folder}/w{r}.zarr", objects, args.store) for r in range(args.repeats)
        ]
        wall, cpu = medians(local)
        found["write_s_per_object_local"] = wall
        found["write_cpu_s_per_object_local"] = cpu
        if count_keys is not None:
            found["keys"] = count_keys(f"{folder}/w0.zarr")
        rates = [loader_rate(f"{folder}/w0.zarr", args.reads) for _ in range(args.repeats)]
        found["loader_views_per_second"] = statistics.median(r[0] for r in rates)
        found["loader_views_per_cpu_second"] = statistics.median(r[1] for r in rates)
    try:
        from moto.server import ThreadedMotoServer
    except ImportError:
        ThreadedMotoServer = None
    if ThreadedMotoServer is not None:
        import logging

        import s3fs

        logging.getLogger("werkzeug").setLevel(logging.ERROR)  # one line per request else
        for k in ("AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY"):
            os.environ.setdefault(k, "test")
        os.environ.setdefault("AWS_DEFAULT_REGION", "us-east-1")
        server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
        server.start()
        try:
            endpoint = f"http://127.0.0.1:{server._server.server_port}"
            options = {"key": "test", "secret": "test", "client_kwargs": {"endpoint_url": endpoint}}
            s3fs.S3FileSystem(**options).mkdir("bench")
            remote = [
                write_seconds(f"s3://bench/w{r}.zarr", objects, args.store, **options)
                for r in range(args.repeats)
            ]
            wall, cpu = medians(remote)
            found["write_s_per_object_s3"] = wall
            found["write_cpu_s_per_object_s3"] = cpu
            reads = max(args.reads // 4, 1)  # each view's range reads are HTTP requests
            rates = [loader_rate("s3://bench/w0.zarr", reads, **options) for _ in range(2)]
            found["loader_reads_s3"] = reads
            found["loader_views_per_second_s3"] = statistics.median(r[0] for r in rates)
            found["loader_views_per_cpu_second_s3"] = statistics.median(r[1] for r in rates)
        finally:
            server.stop()
    print(json.dumps(found, indent=1))
    if args.json is not None:
        args.json.write_text(json.dumps(found, indent=1) + "\n")


if __name__ == "__main__":
    main()
