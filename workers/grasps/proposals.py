"""From a network's per-pixel maps to grasps to execute: the paper's post-processing (SPEC §13).

A model maps a depth image and its intrinsics to three H × W maps: q (grasp quality in
[0, 1]), quaternion (w, x, y, z, the grasp frame in the camera frame, x from the pixel's
contact towards the other) and width (metres). Proposals are the q map's peaks, at least
``peak_distance`` pixels apart, above ``threshold``, at most ``max_proposals``, best first;
each one's contact is re-projected from the input depth at its pixel and moved half its width
along the grasp's x to the TCP.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import maximum_filter

from gpnet_datagen.workers.frames import matrix_from_wxyz

# depth (H, W) float32 metres, intrinsics (3, 3) -> q (H, W), quaternion (H, W, 4), width (H, W)
Model = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class Proposals:
    """Grasps proposed on one image, best first.

    uv : (N, 2) int64 pixel (u, v) of the contact; q : (N,) float64; quaternion : (N, 4)
    float64 (w, x, y, z) camera frame; width : (N,) float64 metres
    """

    uv: np.ndarray
    q: np.ndarray
    quaternion: np.ndarray
    width: np.ndarray

    def __len__(self) -> int:
        return len(self.q)

    def first(self) -> Proposals:
        """The best proposal alone."""
        return Proposals(self.uv[:1], self.q[:1], self.quaternion[:1], self.width[:1])


def select_proposals(
    q: np.ndarray,
    quaternion: np.ndarray,
    width: np.ndarray,
    peak_distance: int = 4,
    threshold: float = 0.4,
    max_proposals: int = 10,
) -> Proposals:
    """Non-maximum suppression of the q map (H, W): pixels that are the largest within
    ``peak_distance`` pixels (a square window, as scikit-image's ``peak_local_max``) and above
    ``threshold``; equal peaks (a plateau) are taken in (v, u) order and each suppresses the
    others within ``peak_distance``; the best ``max_proposals`` by q."""
    q = np.asarray(q, dtype=np.float64)
    peak = (q == maximum_filter(q, size=2 * peak_distance + 1, mode="constant")) & (q > threshold)
    v, u = np.nonzero(peak)  # (v, u) order
    order = np.argsort(-q[v, u], kind="stable")
    v, u = v[order], u[order]
    # greedy suppression, one kept peak per step: at most max_proposals steps, each over
    # every remaining peak at once (a plateau can make thousands of peaks)
    free = np.ones(len(v), bool)
    kept: list[int] = []
    while len(kept) < max_proposals and free.any():
        i = int(np.argmax(free))  # the best peak not yet suppressed
        kept.append(i)
        free &= np.maximum(np.abs(v - v[i]), np.abs(u - u[i])) > peak_distance
    v, u = v[kept], u[kept]
    return Proposals(
        uv=np.stack([u, v], axis=-1).astype(np.int64).reshape(-1, 2),
        q=q[v, u],
        quaternion=np.asarray(quaternion, dtype=np.float64)[v, u].reshape(-1, 4),
        width=np.asarray(width, dtype=np.float64)[v, u],
    )


def camera_grasps(proposals: Proposals, depth: np.ndarray, intrinsics: np.ndarray) -> np.ndarray:
    """T_camera_grasp (N, 4, 4) of each proposal: its contact back-projected from ``depth``
    (H, W) metres at its pixel with ``intrinsics`` (3, 3), moved half the width along the
    grasp's x; NaN where the depth has no measurement at the pixel."""
    contact = back_project(proposals.uv, depth, intrinsics)
    R = matrix_from_wxyz(proposals.quaternion).reshape(-1, 3, 3)
    T = np.tile(np.eye(4), (len(proposals), 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = contact + 0.5 * proposals.width[:, None] * R[:, :, 0]
    return T


def back_project(uv: np.ndarray, depth: np.ndarray, intrinsics: np.ndarray) -> np.ndarray:
    """Camera-frame points (N, 3) of pixels ``uv`` (N, 2) (u, v) at their ``depth`` (H, W)
    metres; NaN where the depth has no measurement."""
    u, v = uv[:, 0], uv[:, 1]
    z = np.asarray(depth, dtype=np.float64)[v, u]
    z = np.where(z > 0, z, np.nan)
    k = intrinsics
    return np.stack([(u - k[0, 2]) / k[0, 0] * z, (v - k[1, 2]) / k[1, 1] * z, z], axis=-1)


def rows_to_maps(
    shape: tuple[int, int],
    uv: np.ndarray,
    score: np.ndarray,
    quaternion: np.ndarray,
    width: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The maps a model would give that scores the rows (``uv`` (R, 2) pixels, ``score`` (R,)
    in [0, 1]) and nothing else: q (H, W) float32, quaternion (H, W, 4), width (H, W)."""
    h, w = shape
    q = np.zeros((h, w), np.float32)
    quat = np.zeros((h, w, 4), np.float32)
    quat[..., 0] = 1.0
    wid = np.zeros((h, w), np.float32)
    u, v = uv[:, 0], uv[:, 1]
    q[v, u], quat[v, u], wid[v, u] = score, quaternion, width
    return q, quat, wid
