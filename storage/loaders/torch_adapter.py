"""A store as torch data (needs the optional ``torch`` extra): ``torch_views``, a map-style
``Dataset`` of dense items, and ``torch_loader``, the same batches from worker processes that
send the stored arrays and sparse rows, not the dense maps. Importing this module does not
import torch."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from gpnet_datagen.storage.layout import DEPTH_UNIT
from gpnet_datagen.storage.loaders.targets import label_maps, last_on_pixel
from gpnet_datagen.storage.loaders.transforms import check_encoding, jet_table
from gpnet_datagen.storage.loaders.view_source import ViewSource

TORCH_HINT = "needs PyTorch: pip install 'gpnet-datagen[torch]'"
_ROWS = ("uv", "q", "quaternion", "width")  # the row columns the dense maps are made from


def torch_views(
    url: str | Path,
    indices: Any = None,
    transform: Callable[[Any], Any] | None = None,
    depth_encoding: str | None = None,
    **storage_options: Any,
):
    """A map-style torch dataset of views, objects' and scenes' alike: each item is a dict of
    tensors (``depth``, ``mask``, ``instance``, ``intrinsics``, ``T_world_camera`` and the
    dense targets ``has_label``, ``q``, ``quaternion``, ``width``). ``indices`` picks views
    (a split); ``transform`` maps the :class:`storage.reader.ViewSample` first (e.g. Kinect
    noise). Every DataLoader worker opens the store itself, so it works with
    ``num_workers > 0``, forked or spawned. With ``depth_encoding`` (``"gpnet"``, the authors'
    input, or ``"opencv"``; :func:`storage.loaders.transforms.encode_depth`) each item also holds
    the network's input ``image`` (3, H, W) float32, made from the (transformed) depth."""
    if depth_encoding is not None:
        check_encoding(depth_encoding)
    try:
        from gpnet_datagen.storage.loaders.torch_dataset import TorchViews
    except ImportError as err:
        raise ImportError(f"torch_views {TORCH_HINT}") from err
    views = TorchViews(url, indices, transform, storage_options)
    views.depth_encoding = depth_encoding
    return views


def torch_loader(
    url: str | Path,
    indices: Any = None,
    transform: Callable[[Any], Any] | None = None,
    *,
    device: Any = None,
    storage_options: dict[str, Any] | None = None,
    depth_encoding: str | None = None,
    **loader_options: Any,
) -> TorchLoader:
    """Batches of views as ``DataLoader(torch_views(url, indices, transform), **loader_options)``
    gives them (the same keys, dtypes and values, in the same order), at a fraction of the
    cost between processes.

    A view's dense maps are about 10 MB at 640 x 480, and a DataLoader worker sends each batch
    to the training process through new shared memory: sending costs more than reading.
    Here the workers send what the store holds, depth steps and instance maps (uint16) and
    the label rows, about 1.2 MB a view; with a ``transform``, its depth, mask and instance
    instead (about 2.1 MB at 640 x 480). Of the rows on one pixel they send the one the dense
    maps keep. The training process makes the dense maps, on ``device`` where one is given
    (a GPU; the camera arrays are float64 and go there too), else on the CPU.

    ``loader_options`` are ``torch.utils.data.DataLoader``'s (``batch_size`` (default 1),
    ``shuffle``, ``num_workers``, ``generator``, ``sampler``, ...), but for ``collate_fn``,
    which is this loader's. ``pin_memory`` pins what the workers send, which speeds its move
    to ``device``; maps made on the CPU are not pinned. ``storage_options`` go to
    :func:`open_dataset` (``torch_views`` takes them as keywords). ``depth_encoding`` adds
    the network's input ``image`` (B, 3, H, W) float32 as ``torch_views`` does, made in the
    training process (on ``device``) from the batch's depth.
    """
    if depth_encoding is not None:
        check_encoding(depth_encoding)
    try:
        import torch  # noqa: F401
    except ImportError as err:
        raise ImportError(f"torch_loader {TORCH_HINT}") from err
    if "collate_fn" in loader_options:
        raise TypeError("torch_loader makes its own collate_fn; leave it out")
    if loader_options.get("batch_size", 1) is None:
        raise TypeError("torch_loader batches views: batch_size must be a positive integer")
    loader = TorchLoader(url, indices, transform, device, storage_options or {}, loader_options)
    loader.depth_encoding = depth_encoding
    return loader


class TorchLoader:
    """Iterable of batches (see :func:`torch_loader`), each a dict of tensors: ``depth``
    (B, H, W) float32 metres, ``mask`` (B, H, W) bool, ``instance`` (B, H, W) int32,
    ``intrinsics`` (B, 3, 3) and ``T_world_camera`` (B, 4, 4) float64, ``has_label``
    (B, H, W) bool, ``q`` and ``width`` (B, H, W) float32, ``quaternion`` (B, H, W, 4)
    float32. ``len`` is the number of batches; ``dataloader`` the DataLoader of the workers'
    packed batches (its ``sampler``, ``batch_size``, ...)."""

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
        views: Any = CompactViews(url, indices, transform, storage_options)
        self.depth_encoding: str | None = None
        self.device = torch.device(device) if device is not None else None
        self.dataloader: Any = DataLoader(views, collate_fn=pack_views, **loader_options)

    def __len__(self) -> int:
        return len(self.dataloader)

    def __iter__(self) -> Iterator[dict[str, Any]]:
        for packed in self.dataloader:
            batch = expand_views(packed, self.device)
            if self.depth_encoding is not None:
                batch["image"] = encoded_image(batch["depth"], self.depth_encoding)
            yield batch


class CompactViews(ViewSource):
    """Views as the workers send them: per view a dict of ``steps`` and ``instance`` (H, W)
    uint16 as stored, or a transform's ``depth``, ``mask`` and ``instance``; ``intrinsics``
    (3, 3), ``T_world_camera`` (4, 4); and the rows the dense maps are made from, ``uv``
    (R, 2), ``q`` (R,), ``quaternion`` (R, 4), ``width`` (R,)."""

    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        if self.transform is None:
            stored = self._open().stored_view(self._index(i))
            steps, instance, intrinsics, T_world_camera, labels = stored
            images = {"steps": steps, "instance": instance}
        else:
            sample = self._sample(i)
            images = {"depth": sample.depth, "mask": sample.mask, "instance": sample.instance}
            intrinsics, T_world_camera = sample.intrinsics, sample.T_world_camera
            labels = sample.labels
        kept = last_on_pixel(labels["uv"], images.get("mask", images["instance"]).shape)
        rows = {name: labels[name][kept] for name in _ROWS}
        return images | {"intrinsics": intrinsics, "T_world_camera": T_world_camera} | rows


def pack_views(items: list[dict[str, np.ndarray]]) -> dict[str, Any]:
    """A batch of :class:`CompactViews` items as a worker sends it: each image and camera
    array stacked (B, ...), the rows of all views concatenated (R, ...) with their count
    per view ``rows`` (B,) int64. uint16 arrays go as int16 bits (torch moves few uint16
    operations to a GPU), their names in ``unsigned``."""
    import torch

    out: dict[str, Any] = {"unsigned": ()}
    for name in items[0]:
        join = np.concatenate if name in _ROWS else np.stack
        stacked = join([item[name] for item in items])
        if stacked.dtype == np.uint16:
            stacked, out["unsigned"] = stacked.view(np.int16), (*out["unsigned"], name)
        out[name] = torch.from_numpy(stacked)
    out["rows"] = torch.tensor([len(item["q"]) for item in items])
    return out


def expand_views(packed: dict[str, Any], device: Any) -> dict[str, Any]:
    """The batch :class:`TorchLoader` yields (the items of ``torch_views``, collated) from a
    packed one (:func:`pack_views`), on ``device`` (None: the CPU)."""
    import torch

    unsigned = packed.pop("unsigned")
    p = {k: v if device is None else v.to(device, non_blocking=True) for k, v in packed.items()}
    for name in unsigned:  # the int16 bits as uint16 values: steps and instance widened
        if name in ("steps", "instance"):
            p[name] = p[name].to(torch.int32).bitwise_and_(0xFFFF)
        else:  # a transform's uint16 array stays uint16, as torch_views gives it
            p[name] = p[name].view(torch.uint16)
    instance = p["instance"].to(torch.int32)
    if "steps" in p:  # as Dataset.__getitem__ converts them: float32 steps x float32 unit
        unit = torch.tensor(DEPTH_UNIT, dtype=torch.float32, device=instance.device)
        depth = p["steps"].to(torch.float32).mul_(unit)
        mask = instance > 0
    else:
        depth, mask = p["depth"], p["mask"]
    views = torch.arange(len(p["rows"]), device=instance.device)
    batch = torch.repeat_interleave(views, p["rows"], output_size=len(p["q"]))
    maps = label_maps(
        mask,
        (batch, p["uv"][:, 1].long(), p["uv"][:, 0].long()),
        p["q"].to(torch.float32),
        p["quaternion"].to(torch.float32),
        p["width"].to(torch.float32),
        lambda shape: torch.zeros(shape, dtype=torch.float32, device=instance.device),
    )
    cameras = {"intrinsics": p["intrinsics"], "T_world_camera": p["T_world_camera"]}
    return {"depth": depth, "mask": mask, "instance": instance} | cameras | maps


def encoded_image(depth: Any, encoding: str, near: float = 0.4, far: float = 1.4) -> Any:
    """:func:`storage.loaders.transforms.encode_depth` in torch, on the depth's device: depth (…,
    H, W) float32 metres -> (…, 3, H, W) float32, the same values as the numpy encoding gives."""
    import torch

    table = torch.from_numpy(jet_table(encoding)).to(depth.device)
    if encoding == "opencv":
        index = torch.round((depth.clamp(near, far) - near) * (255.0 / (far - near))).long()
    else:  # as transforms.jet_index: each step in float64, kept in the depth's float type
        kept = depth.dtype if depth.dtype in (torch.float32, torch.float64) else torch.float64
        shifted = (depth.to(torch.float64) - near).to(kept)
        norm = (shifted.to(torch.float64) / (far - near)).to(kept)
        index = torch.floor(norm * len(table)).clamp_(0, len(table) - 1).long()
    return table[index].movedim(-1, -3).contiguous()
