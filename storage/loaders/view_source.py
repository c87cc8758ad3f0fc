"""The views of a store as a torch dataset reads them, without torch: :class:`ViewSource`,
the base of ``torch_views``' dataset (``storage/loaders/torch_dataset.py``) and of
``torch_loader``'s (``storage/loaders/torch_adapter.py``), each of which imports it from
here."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from gpnet_datagen.storage.reader import Dataset, open_dataset


class ViewSource:
    """The views ``indices`` (default: all) of the store at ``url``, ``transform`` applied;
    each process opens the store itself (a DataLoader worker included)."""

    def __init__(
        self,
        url: str | Path,
        indices: Any,
        transform: Callable[[Any], Any] | None,
        storage_options: dict[str, Any],
    ) -> None:
        self.url, self.indices, self.transform = url, indices, transform
        self.storage_options = storage_options
        self._dataset: Dataset | None = None
        views = len(self._open())
        if indices is not None and len(indices):
            chosen = np.asarray(indices)
            if chosen.min() < -views or chosen.max() >= views:  # said now, not in a worker
                raise IndexError(
                    f"indices in [{chosen.min()}, {chosen.max()}] for a store of {views} views"
                )
        self._length = len(indices) if indices is not None else views
        self._dataset = None  # opened again in each worker process

    def _open(self) -> Dataset:
        if self._dataset is None:
            self._dataset = open_dataset(self.url, **self.storage_options)
        return self._dataset

    def __len__(self) -> int:
        return self._length

    def _index(self, i: int) -> int:
        return int(self.indices[i]) if self.indices is not None else i

    def _sample(self, i: int) -> Any:
        sample = self._open()[self._index(i)]
        return sample if self.transform is None else self.transform(sample)

    def __getstate__(self) -> dict[str, Any]:
        return self.__dict__ | {"_dataset": None}
