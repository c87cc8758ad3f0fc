"""A thin ``torch.utils.data.Dataset`` over a store (needs the optional ``torch`` extra)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from gpnet_datagen.storage.reader import Dataset, open_dataset
from gpnet_datagen.storage.targets import dense_targets


def torch_views(
    url: str | Path,
    indices: Any = None,
    transform: Callable[[Any], Any] | None = None,
    **storage_options: Any,
):
    """A map-style torch dataset of views, objects' and scenes' alike: each item is a dict of
    tensors (``depth``, ``mask``, ``instance``, ``intrinsics``, ``T_world_camera`` and the
    dense targets ``has_label``, ``q``, ``quaternion``, ``width``). ``indices`` picks views
    (a split); ``transform`` maps the :class:`storage.reader.ViewSample` first (e.g. Kinect
    noise). Every DataLoader worker
    opens the store itself, so it works with ``num_workers > 0``."""
    try:
        import torch
        from torch.utils.data import Dataset as TorchDataset
    except ImportError as err:
        raise ImportError("torch_views needs PyTorch: pip install 'gpnet-datagen[torch]'") from err

    class TorchViews(TorchDataset):
        def __init__(self) -> None:
            self._dataset: Dataset | None = None
            self._length = len(indices) if indices is not None else len(self._open())
            self._dataset = None  # opened again in each worker process

        def _open(self) -> Dataset:
            if self._dataset is None:
                self._dataset = open_dataset(url, **storage_options)
            return self._dataset

        def __len__(self) -> int:
            return self._length

        def __getitem__(self, i: int) -> dict[str, Any]:
            index = int(indices[i]) if indices is not None else i
            sample = self._open()[index]
            if transform is not None:
                sample = transform(sample)
            item = {
                "depth": torch.from_numpy(sample.depth),
                "mask": torch.from_numpy(sample.mask),
                # int32: torch has few uint16 operations; 0 = no object, k = k-th object
                "instance": torch.from_numpy(sample.instance.astype(np.int32)),
                "intrinsics": torch.from_numpy(sample.intrinsics),
                "T_world_camera": torch.from_numpy(sample.T_world_camera),
            }
            item.update({k: torch.from_numpy(v) for k, v in dense_targets(sample).items()})
            return item

        def __getstate__(self) -> dict[str, Any]:
            return {"_length": self._length, "_dataset": None}

    return TorchViews()
