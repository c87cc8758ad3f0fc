"""Peak memory: a worker over a long run, and the driver against the catalogue's size.

    python benchmarks/memory.py [--objects 30] [--entries 100000]

Worker: the largest RSS of any ``process_object`` worker, sampled every 0.2 s, over a run of
``--objects`` default-catalogue objects (paper preset, 2 CPUs). Driver: the peak RSS of
``datagen run --max-objects 4`` on a catalogue of 10 entries (baseline) and of ``--entries``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pybullet_data

from gpnet_datagen.datagen.bench.bench_scaling import WorkerMemory

SOURCE = Path(pybullet_data.getDataPath()) / "random_urdfs" / "000"


def driver_peak_mb(catalogue: Path, output: Path) -> float:
    command = [
        sys.executable,
        "-m",
        "gpnet_datagen.datagen.cli",
        "run",
        "--catalogue",
        str(catalogue),
        "--max-objects",
        "4",
        "--num-cpus",
        "2",
        "--quiet",
        "--output",
        str(output),
    ]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    _, status, usage = os.wait4(process.pid, 0)
    if status != 0:
        raise RuntimeError(f"datagen run failed with status {status}")
    return usage.ru_maxrss / 1024


def catalogue_of(folder: Path, entries: int) -> Path:
    folder.mkdir()
    mesh = (SOURCE / "000.obj").resolve()
    text = (SOURCE / "000.urdf").read_text().replace('filename="000.obj"', f'filename="{mesh}"')
    for i in range(entries):
        (folder / f"{i:06d}.urdf").write_text(text)
    return folder


def worker_peak_mb(objects: int, output: Path) -> float:
    sampler = WorkerMemory()
    sampler.start()
    try:
        subprocess.run(
            [
                sys.executable,
                "-m",
                "gpnet_datagen.datagen.cli",
                "run",
                "--preset",
                "paper",
                "--max-objects",
                str(objects),
                "--num-cpus",
                "2",
                "--quiet",
                "--output",
                str(output),
            ],
            check=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    finally:
        sampler.stop()
    return sampler.peak_mb


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=30)
    parser.add_argument("--entries", type=int, default=100_000)
    args = parser.parse_args()
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        small = driver_peak_mb(catalogue_of(root / "small", 10), root / "small.zarr")
        start = time.perf_counter()
        big_catalogue = catalogue_of(root / "big", args.entries)
        made = time.perf_counter() - start
        big = driver_peak_mb(big_catalogue, root / "big.zarr")
        worker = worker_peak_mb(args.objects, root / "paper.zarr")
    print(
        f"driver peak RSS: {small:.0f} MB with 10 entries, {big:.0f} MB with "
        f"{args.entries:,} entries ({big / small:.2f}x; catalogue written in {made:.0f} s)"
    )
    print(
        f"worker peak RSS over {args.objects} paper-preset objects: {worker:.0f} MB "
        "(target <= 400 MB)"
    )


if __name__ == "__main__":
    main()
