"""Dense training targets of a view from its sparse label rows (SPEC §8), for numpy and torch
alike; the input transforms are in ``storage/loaders/transforms.py``."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np


def dense_targets(sample: Any) -> dict[str, np.ndarray]:
    """H x W maps of one view from its label rows (SPEC §8).

    has_label : (H, W) bool, a loss applies: label pixels and every off-object pixel
    q : (H, W) float32, the row's q at label pixels, 0 elsewhere (off-object = negative)
    quaternion : (H, W, 4) float32, (w, x, y, z) camera frame at label pixels, 0 elsewhere
    width : (H, W) float32, metres at label pixels, 0 elsewhere

    Where rows share a pixel (a stored view has one row a pixel; a transform may move rows
    together) the last of them gives the pixel's values (:func:`last_on_pixel`).
    """
    labels = sample.labels
    kept = last_on_pixel(labels["uv"], sample.mask.shape)
    uv = labels["uv"][kept]
    return label_maps(
        sample.mask,
        (uv[:, 1], uv[:, 0]),
        labels["q"][kept].astype(np.float32),
        labels["quaternion"][kept],
        labels["width"][kept],
        lambda shape: np.zeros(shape, np.float32),
    )


def last_on_pixel(uv: np.ndarray, shape: tuple[int, ...]) -> np.ndarray | slice:
    """The rows (R, 2) (u, v) to keep, one a pixel of an image of ``shape`` (H, W): the last
    row on each pixel, as indices (K,) ascending; ``slice(None)`` (all) where the rows are in
    (v, u) order, one a pixel, as a stored view's are. Scatters with a pixel twice leave its
    winner unspecified (numpy's and torch's alike), so the maps are made from these rows
    only. ``ValueError`` where a row lies off the image (a transform that moved it there):
    numpy and torch would wrap a negative index onto the image's other side."""
    height, width = shape[-2:]
    if len(uv) and (uv.min() < 0 or uv[:, 0].max() >= width or uv[:, 1].max() >= height):
        raise ValueError(
            f"labels.uv: rows off the {width} x {height} image (u in "
            f"[{uv[:, 0].min()}, {uv[:, 0].max()}], v in [{uv[:, 1].min()}, {uv[:, 1].max()}])"
        )
    key = uv[:, 1].astype(np.int64) * width + uv[:, 0]
    if np.all(key[1:] > key[:-1]):
        return slice(None)
    _, last = np.unique(key[::-1], return_index=True)
    return np.sort(len(key) - 1 - last)


def label_maps(
    mask: Any,
    at: tuple[Any, ...],
    q: Any,
    quaternion: Any,
    width: Any,
    zeros: Callable[[tuple], Any],
) -> dict[str, Any]:
    """The maps of :func:`dense_targets` for one view or a batch, in numpy or in torch.

    mask : (..., H, W) object pixels, bool or nonzero numbers (a transform's resized uint8
    mask); at : the index arrays of the rows' pixels into it, (v, u) for a view, (batch, v, u)
    for a batch, no pixel twice; q (R,), quaternion (R, 4), width (R,) : the rows' values,
    float32, of the same library as ``mask``; zeros : float32 zeros of a given shape, of that
    library.
    """
    has_label = mask == 0  # bool off the objects, whatever the mask's dtype (~ flips bits)
    has_label[at] = True
    maps = {"has_label": has_label}
    for name, values, shape in (
        ("q", q, mask.shape),
        ("quaternion", quaternion, (*mask.shape, 4)),
        ("width", width, mask.shape),
    ):
        maps[name] = zeros(shape)
        maps[name][at] = values
    return maps
