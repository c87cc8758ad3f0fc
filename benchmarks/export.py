"""Size and time of ``datagen export --format gpnet`` per 1,000 views, on a mini-preset store.

    python benchmarks/export.py [--store URL] [--json docs/export-bench.json]

Without ``--store``, makes the mini preset's store first (``datagen run --quiet --num-cpus 2``,
8 objects, about 195 views) in a temporary folder. Then, in this one process: the baseline,
every view read through the reader (``open_dataset(url)[i]``, the floor any export pays);
the export with clean depth; and with Kinect-noised depth. Prints seconds and bytes per
1,000 views and each export's time as a ratio of the baseline's.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

from gpnet_datagen.datagen.cli import main as datagen
from gpnet_datagen.storage.checks.data_digest import data_digest
from gpnet_datagen.storage.info import store_info
from gpnet_datagen.storage.reader import open_dataset


def folder_bytes(path: Path) -> int:
    """Bytes of every file under ``path``."""
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def measure(url: str, folder: Path) -> dict:
    """The figures of one store: baseline read, clean and noisy exports, steady state (the
    export's imports are made before the clocks start: a command pays them once, about 5 s)."""
    import gpnet_datagen.datagen.export  # noqa: F401
    import gpnet_datagen.render.labels  # noqa: F401

    ds = open_dataset(url)
    views = len(ds)
    started = time.perf_counter()
    for i in range(views):
        ds[i]
    read = time.perf_counter() - started
    figures: dict = {
        "views": views,
        "store_bytes_per_1000_views": store_info(url)["bytes_per_view"] * 1000,
        "read_seconds_per_1000_views": read / views * 1000,
    }
    for depth in ("clean", "noisy"):
        out = folder / f"export-{depth}"
        started = time.perf_counter()
        code = datagen(["export", url, str(out), "--quiet", "--depth", depth])
        seconds = time.perf_counter() - started
        if code != 0:
            raise SystemExit(f"datagen export --depth {depth} failed ({code})")
        figures[depth] = {
            "seconds_per_1000_views": seconds / views * 1000,
            "bytes_per_1000_views": folder_bytes(out) / views * 1000,
            "tensors_files_per_view": len(list((out / "tensors").iterdir())) / views,
            "ratio_to_read": seconds / read,
        }
    return figures


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", help="an existing store (default: make the mini preset's)")
    parser.add_argument("--json", type=Path, help="write the figures here")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        url = args.store
        if url is None:
            url = str(folder / "mini.zarr")
            if datagen(["run", "--quiet", "--num-cpus", "2", "--output", url]) != 0:
                raise SystemExit("datagen run failed")
        figures = measure(url, folder)
        figures["data_sha256"] = data_digest(url)
    figures["store"] = "given" if args.store else "mini preset (datagen run --num-cpus 2)"
    figures["machine"] = f"{platform.machine()}, {platform.python_version()}"
    for depth in ("clean", "noisy"):
        f = figures[depth]
        print(
            f"{depth}: {f['seconds_per_1000_views']:.1f} s and "
            f"{f['bytes_per_1000_views'] / 1e6:.1f} MB per 1,000 views "
            f"({f['ratio_to_read']:.1f}x reading the views)"
        )
    print(
        f"baseline read: {figures['read_seconds_per_1000_views']:.2f} s per 1,000 views; "
        f"the store: {figures['store_bytes_per_1000_views'] / 1e6:.1f} MB per 1,000 views"
    )
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
