"""Oriented boxes against axis-aligned boxes in closed form: the separating axis test."""

from __future__ import annotations

import numpy as np

_EPS = 1e-9  # keeps the cross axes of parallel edges from reading as separating


def boxes_overlap(
    centres: np.ndarray,
    rotations: np.ndarray,
    halves: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
) -> np.ndarray:
    """Whether each oriented box meets each axis-aligned box: (N, U) bool (touching counts).

    centres : (N, 3) world; rotations : (N, 3, 3), columns the box axes in the world; halves :
    (N, 3) half extents along those axes. low, high : (U, 3) world min and max corners. The
    15 axes of the separating axis test (the 3 world axes, the 3 box axes, their 9 crosses),
    vectorised over every pair.
    """
    e = ((high - low) / 2.0)[None]  # (1, U, 3)
    t = ((high + low) / 2.0)[None] - centres[:, None]  # (N, U, 3) world
    R = rotations[:, None]  # (N, 1, 3, 3): R[i, j] = world axis i · box axis j
    A = np.abs(R) + _EPS
    h = halves[:, None]  # (N, 1, 3)
    apart = np.zeros(t.shape[:2], dtype=bool)
    for i in range(3):  # world axes
        apart |= np.abs(t[..., i]) > e[..., i] + np.sum(h * A[..., i, :], axis=-1)
    along = np.einsum("nuk,nukj->nuj", t, np.broadcast_to(R, (*t.shape[:2], 3, 3)))
    for j in range(3):  # box axes
        apart |= np.abs(along[..., j]) > np.sum(e * A[..., :, j], axis=-1) + h[..., j]
    for i in range(3):  # world axis i x box axis j
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        for j in range(3):
            j1, j2 = (j + 1) % 3, (j + 2) % 3
            ra = e[..., i1] * A[..., i2, j] + e[..., i2] * A[..., i1, j]
            rb = h[..., j1] * A[..., i, j2] + h[..., j2] * A[..., i, j1]
            gap = np.abs(t[..., i2] * R[..., i1, j] - t[..., i1] * R[..., i2, j])
            apart |= gap > ra + rb
    return ~apart
