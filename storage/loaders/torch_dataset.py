"""The ``torch.utils.data.Dataset`` of :func:`storage.loaders.torch_adapter.torch_views`. It imports
torch, so only ``torch_views`` imports it, when called; a worker process that unpickles the
dataset (the ``spawn`` start method, macOS's default) finds the class here by its name."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset as TorchDataset

from gpnet_datagen.storage.loaders.targets import dense_targets
from gpnet_datagen.storage.loaders.transforms import encode_depth
from gpnet_datagen.storage.loaders.view_source import ViewSource


class TorchViews(ViewSource, TorchDataset):
    """Each item a dict of tensors: ``depth`` (H, W) float32 metres, ``mask`` (H, W) bool,
    ``instance`` (H, W) int32, ``intrinsics`` (3, 3) and ``T_world_camera`` (4, 4) float64,
    and :func:`storage.loaders.targets.dense_targets`' maps; with a ``depth_encoding``, ``image``
    (3, H, W) float32 (:func:`storage.loaders.transforms.encode_depth`)."""

    depth_encoding: str | None = None

    def __getitem__(self, i: int) -> dict[str, Any]:
        sample = self._sample(i)
        # contiguous: torch takes no negative strides (a transform's flipped image)
        item = {
            "depth": torch.from_numpy(np.ascontiguousarray(sample.depth)),
            "mask": torch.from_numpy(np.ascontiguousarray(sample.mask)),
            # int32: torch has few uint16 operations; 0 = no object, k = k-th object
            "instance": torch.from_numpy(sample.instance.astype(np.int32)),
            "intrinsics": torch.from_numpy(np.ascontiguousarray(sample.intrinsics)),
            "T_world_camera": torch.from_numpy(np.ascontiguousarray(sample.T_world_camera)),
        }
        item.update({k: torch.from_numpy(v) for k, v in dense_targets(sample).items()})
        if self.depth_encoding is not None:
            item["image"] = torch.from_numpy(encode_depth(sample.depth, self.depth_encoding))
        return item
