"""What ``datagen bench`` measures of the reading side: views a second through
``open_dataset`` (shuffled and in store order) and through the torch adapter."""

from __future__ import annotations

import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from gpnet_datagen.storage.loaders.targets import dense_targets
from gpnet_datagen.storage.reader import open_dataset


def loader_rates(url: Path, reads: int) -> dict[str, float]:
    """Views per second with dense targets, one process: in random order and in store order;
    and the floor, the same decoding alone in random order: blosc on the view's two image
    chunks (its depth steps and instance map) and on the blocks of its row chunks that hold
    its rows."""
    from numcodecs import blosc

    from gpnet_datagen.storage.chunks import decode_range, row_chunks
    from gpnet_datagen.storage.layout import ROW_CHUNK

    ds = open_dataset(url)
    order = np.random.default_rng(0).integers(0, len(ds), reads)
    out = {}
    for name, indices in (("random", order), ("in_order", np.arange(min(reads, len(ds))))):
        for i in indices[:20]:  # open every group first
            dense_targets(ds[int(i)])
        start = time.perf_counter()
        for i in indices:
            dense_targets(ds[int(i)])
        out[name] = len(indices) / (time.perf_counter() - start)
    images, ranges = [], []
    for i in order:
        k, j = ds._group_of(int(i))
        views = ds._handle(ds._groups[k][0])
        a, b = int(views.offsets[j]), int(views.offsets[j + 1])
        reader = views._images  # a view's chunks: its depth steps, its instance map
        images += [(c, reader.chunk_shape, np.uint16) for c in reader.stored_item_now(j)]
        for r in (views._ints, views._floats):
            row = r.chunk_shape[1] * r.dtype.itemsize
            for c in row_chunks(a, b, ROW_CHUNK):
                lo, hi = max(a - c * ROW_CHUNK, 0), min(b - c * ROW_CHUNK, ROW_CHUNK)
                ranges.append((_stored_chunk(r, c), lo * row, hi * row))
    start = time.perf_counter()
    for data, shape, dtype in images:
        blosc.decompress(data, np.empty(shape, dtype))
    for data, lo, hi in ranges:
        decode_range(data, lo, hi)
    out["floor"] = len(order) / (time.perf_counter() - start)
    return out


def _stored_chunk(reader: Any, k: int) -> bytes:
    """The compressed bytes of chunk ``k`` of a local sharded array, CRC32C cut off."""
    return reader.stored_now(k)


def torch_rates(
    url: Path, reads: int, workers: tuple[int, ...] = (1, 2, 4)
) -> dict[str, dict[int, float]]:
    """Views per second in batches of 8, shuffled, with each number of worker processes (their
    start-up left out), by path: ``dataloader``, a DataLoader over ``torch_views`` (the workers
    send the dense maps), and ``torch_loader`` (they send the stored arrays and rows, the
    maps are made here); empty without torch."""
    try:
        import torch
        from torch.utils.data import DataLoader
    except ImportError:
        return {}
    from gpnet_datagen.storage.loaders.torch_adapter import torch_loader, torch_views

    def loaders(n: int) -> dict[str, Any]:
        options = {"batch_size": 8, "shuffle": True, "num_workers": n}
        return {
            "dataloader": DataLoader(
                torch_views(url), generator=torch.Generator().manual_seed(0), **options
            ),
            "torch_loader": torch_loader(
                url, generator=torch.Generator().manual_seed(0), **options
            ),
        }

    out: dict[str, dict[int, float]] = {"dataloader": {}, "torch_loader": {}}
    for n in workers:
        with warnings.catch_warnings():  # 4 workers on fewer cores is the point here
            warnings.filterwarnings("ignore", message="This DataLoader will create")
            for name, loader in loaders(n).items():
                batches = iter(loader)
                next(batches)  # every worker started and serving
                count, start = 0, time.perf_counter()
                for batch in batches:
                    count += len(batch["depth"])
                    if count >= reads:
                        break
                out[name][n] = count / (time.perf_counter() - start)
                del batches
    return out
