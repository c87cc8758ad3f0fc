"""A store as torch data (needs the optional ``torch`` extra): ``torch_views``, a map-style
``Dataset`` of dense items, and ``torch_loader``, the same batches from worker processes that
send the stored arrays and sparse rows, not the dense maps."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from gpnet_datagen.storage.layout import DEPTH_UNIT
from gpnet_datagen.storage.reader import Dataset, open_dataset
from gpnet_datagen.storage.targets import dense_targets, label_maps, last_on_pixel

TORCH_HINT = "needs PyTorch: pip install 'gpnet-datagen[torch]'"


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
        views = __getattr__("TorchViews")
    except ImportError as err:
        raise ImportError(f"torch_views {TORCH_HINT}") from err
    return views(url, indices, transform, storage_options)


def __getattr__(name: str) -> Any:
    """``TorchViews``, the ``torch.utils.data.Dataset`` of :func:`torch_views`, made when first
    asked for: this module imports without torch, and a worker process that unpickles the
    dataset (the ``spawn`` start method, macOS's default) finds the class by its name."""
    if name != "TorchViews":
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    if name in globals():
        return globals()[name]
    import torch
    from torch.utils.data import Dataset as TorchDataset

    class TorchViews(TorchDataset, _StoreViews):
        def __getitem__(self, i: int) -> dict[str, Any]:
            sample = self._sample(i)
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

    TorchViews.__module__, TorchViews.__qualname__ = __name__, "TorchViews"
    globals()["TorchViews"] = TorchViews
    return TorchViews


class _StoreViews:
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
        self._length = len(indices) if indices is not None else len(self._open())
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


def torch_loader(
    url: str | Path,
    indices: Any = None,
    transform: Callable[[Any], Any] | None = None,
    *,
    device: Any = None,
    storage_options: dict[str, Any] | None = None,
    **loader_options: Any,
) -> TorchLoader:
    """Batches of views as ``DataLoader(torch_views(url, indices, transform), **loader_options)``
    gives them (the same keys, dtypes and values, in the same order), at a fraction of the
    cost between processes.

    A view's dense maps are about 10 MB at 640 x 480, and a DataLoader worker sends each batch
    to the training process through new shared memory: sending costs more than reading.
    Here the workers send what the store holds, depth steps and instance maps (uint16) and the
    label rows (the transformed depth, mask and instance where ``transform`` is given, and of
    two rows on one pixel only the one the dense maps keep), and the training process makes
    the dense maps on ``device`` (default: the CPU), a GPU included.

    ``loader_options`` are ``torch.utils.data.DataLoader``'s (``batch_size`` (default 1),
    ``shuffle``, ``num_workers``, ``generator``, ``pin_memory``, ...), but for ``collate_fn``,
    which is this loader's; ``storage_options`` go to :func:`open_dataset`.
    """
    try:
        import torch  # noqa: F401
    except ImportError as err:
        raise ImportError(f"torch_loader {TORCH_HINT}") from err
    for name in ("collate_fn", "batch_sampler"):
        if name in loader_options:
            raise TypeError(f"torch_loader makes its own {name}; leave it out")
    if loader_options.get("batch_size", 1) is None:
        raise TypeError("torch_loader batches views: batch_size must be a positive integer")
    return TorchLoader(url, indices, transform, device, storage_options or {}, loader_options)


class TorchLoader:
    """Iterable of batches (see :func:`torch_loader`); ``len`` is the number of batches."""

    def __init__(
        self,
        url: str | Path,
        indices: Any,
        transform: Callable[[Any], Any] | None,
        device: Any,
        storage_options: dict[str, Any],
        loader_options: dict[str, Any],
    ) -> None:
        import torch
        from torch.utils.data import DataLoader

        # a map-style dataset by its methods (torch.utils.data.Dataset is imported lazily)
        views: Any = _StoredViews(url, indices, transform, storage_options)
        self.device = torch.device(device) if device is not None else None
        self.loader: Any = DataLoader(views, collate_fn=_pack, **loader_options)

    def __len__(self) -> int:
        return len(self.loader)

    def __iter__(self) -> Iterator[dict[str, Any]]:
        for packed in self.loader:
            yield _expand(packed, self.device)


class _StoredViews(_StoreViews):
    """Views as the workers send them (see :func:`_pack`)."""

    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        if self.transform is None:
            stored = self._open().stored_view(self._index(i))
            steps, instance, intrinsics, T_world_camera, labels = stored
            images = {"steps": steps, "instance": instance}
        else:
            sample = self._sample(i)
            images = {"depth": sample.depth, "mask": sample.mask, "instance": sample.instance}
            intrinsics, T_world_camera, labels = (
                sample.intrinsics,
                sample.T_world_camera,
                sample.labels,
            )
        # the rows dense_targets makes the maps from
        kept = last_on_pixel(labels["uv"], images.get("mask", images["instance"]).shape[-1])
        return images | {
            "intrinsics": intrinsics,
            "T_world_camera": T_world_camera,
            "uv": labels["uv"][kept],
            "q": labels["q"][kept],
            "quaternion": labels["quaternion"][kept],
            "width": labels["width"][kept],
        }


def _pack(items: list[dict[str, np.ndarray]]) -> dict[str, Any]:
    """A batch as a worker sends it: each image and camera array stacked (B, ...), the rows
    of all views concatenated (R, ...) with their count per view ``rows`` (B,); uint16 arrays
    sent as int16 bits (torch has few uint16 operations, fewer still on a GPU), their names
    in ``unsigned``."""
    import torch

    out: dict[str, Any] = {"unsigned": ()}
    for name in items[0]:
        if name in _ROWS:
            stacked = np.concatenate([item[name] for item in items])
        else:
            stacked = np.stack([item[name] for item in items])
        if stacked.dtype == np.uint16:
            stacked, out["unsigned"] = stacked.view(np.int16), (*out["unsigned"], name)
        out[name] = torch.from_numpy(stacked)
    out["rows"] = torch.tensor([len(item["q"]) for item in items])
    return out


_ROWS = ("uv", "q", "quaternion", "width")


def _expand(packed: dict[str, Any], device: Any) -> dict[str, Any]:
    """The batch of dense items (as torch_views' items batched) from a packed one
    (:func:`_pack`), on ``device`` (None: where it is)."""
    import torch

    unsigned = packed.pop("unsigned")
    p = {k: v if device is None else v.to(device, non_blocking=True) for k, v in packed.items()}
    for name in unsigned:  # int16 bits back to their uint16 values
        p[name] = p[name].to(torch.int32).bitwise_and_(0xFFFF)
    instance = p["instance"].to(torch.int32)
    if "steps" in p:  # as the reader converts them: float32 steps times the float32 unit
        unit = torch.tensor(DEPTH_UNIT, dtype=torch.float32, device=instance.device)
        depth = p["steps"].to(torch.float32).mul_(unit)
        mask = instance > 0
    else:
        depth, mask = p["depth"], p["mask"]
    views = torch.arange(len(p["rows"]), device=instance.device)
    at = torch.repeat_interleave(views, p["rows"]), p["uv"][:, 1].long(), p["uv"][:, 0].long()
    values = [p[name].to(torch.float32) for name in ("q", "quaternion", "width")]
    targets = label_maps(
        ~mask,
        at,
        values,
        lambda shape: torch.zeros(shape, dtype=torch.float32, device=instance.device),
    )
    return {
        "depth": depth,
        "mask": mask,
        "instance": instance,
        "intrinsics": p["intrinsics"],
        "T_world_camera": p["T_world_camera"],
    } | targets
