"""Dense training targets and the network's input transforms (SPEC §8)."""

from __future__ import annotations

from typing import Any

import numpy as np


def dense_targets(sample: Any) -> dict[str, np.ndarray]:
    """H x W maps of one view from its label rows (SPEC §8).

    has_label : (H, W) bool, a loss applies: label pixels and every off-object pixel
    q : (H, W) float32, the row's q at label pixels, 0 elsewhere (off-object = negative)
    quaternion : (H, W, 4) float32, (w, x, y, z) camera frame at label pixels, 0 elsewhere
    width : (H, W) float32, metres at label pixels, 0 elsewhere
    """
    h, w = sample.mask.shape
    labels = sample.labels
    u, v = labels["uv"][:, 0], labels["uv"][:, 1]
    has_label = ~sample.mask
    has_label[v, u] = True
    q = np.zeros((h, w), np.float32)
    q[v, u] = labels["q"]
    quaternion = np.zeros((h, w, 4), np.float32)
    quaternion[v, u] = labels["quaternion"]
    width = np.zeros((h, w), np.float32)
    width[v, u] = labels["width"]
    return {"has_label": has_label, "q": q, "quaternion": quaternion, "width": width}
