"""The reference network of examples/train.py, importable where a checkpoint is used
(``datagen evaluate --policy model``). Needs PyTorch, the optional extra."""

from __future__ import annotations

import functools
from typing import Any

NETWORK = "gpnet-datagen-reference-encoder-decoder"  # the name checkpoints record


def build_model(channels: int = 16) -> Any:
    """A small fully-convolutional encoder-decoder: (B, 3, h, w) -> (B, 6, ~h, ~w) raw maps
    (q logit, 4 quaternion, width); two stride-2 convolutions down, two upsamplings back."""
    from torch import nn

    c = channels

    def conv(cin: int, cout: int, stride: int = 1) -> list:
        return [nn.Conv2d(cin, cout, 3, stride=stride, padding=1), nn.ReLU(inplace=True)]

    up = functools.partial(nn.Upsample, scale_factor=2, mode="bilinear", align_corners=False)
    return nn.Sequential(
        *conv(3, c),
        *conv(c, 2 * c, stride=2),
        *conv(2 * c, 2 * c, stride=2),
        *conv(2 * c, 2 * c),
        up(),
        *conv(2 * c, c),
        up(),
        *conv(c, c),
        nn.Conv2d(c, 6, 1),
    )


def predict(model: Any, image: Any) -> dict[str, Any]:
    """Per-pixel outputs for ``image`` (B, 3, h, w): ``q_logit`` (B, h, w), ``quaternion``
    (B, h, w, 4) unit length, ``width`` (B, h, w) metres."""
    import torch.nn.functional as F

    out = model(image)
    if out.shape[-2:] != image.shape[-2:]:  # sizes not divisible by 4
        out = F.interpolate(out, size=image.shape[-2:], mode="bilinear", align_corners=False)
    quaternion = F.normalize(out[:, 1:5], dim=1, eps=1e-6).permute(0, 2, 3, 1)
    return {"q_logit": out[:, 0], "quaternion": quaternion, "width": out[:, 5]}
