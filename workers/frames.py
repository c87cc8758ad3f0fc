"""Small batched vector and rotation helpers shared by the geometry modules."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def normalize(vectors: np.ndarray, eps: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors along the last axis and a validity mask (norm > ``eps``).

    vectors : (..., 3) float64. Returns ``(unit (..., 3), valid (...))``; invalid rows are zero.
    """
    norm = np.linalg.norm(vectors, axis=-1)
    valid = norm > eps
    unit = np.where(valid[..., None], vectors / np.where(valid, norm, 1.0)[..., None], 0.0)
    return unit, valid


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross`` of (..., 3) vectors, the same products and differences (the same bits)
    without its axis handling, which costs more than the arithmetic on a view's ~100
    grasps or on one camera's axes."""
    a, b = np.asarray(a), np.asarray(b)
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def tangent_basis(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents ``t1, t2`` (n, 3) with ``(t1, t2, normal)`` right-handed."""
    helper = np.where(
        (np.abs(normals[:, 0]) < 0.9)[:, None], np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    )
    t1, _ = normalize(np.cross(helper, normals))
    t2 = np.cross(normals, t1)
    return t1, t2


def rotations_from_vectors(rotvecs: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from rotation vectors (..., 3) (axis times angle, rad)."""
    flat = rotvecs.reshape(-1, 3)
    return Rotation.from_rotvec(flat).as_matrix().reshape(*rotvecs.shape[:-1], 3, 3)


def angle_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle in radians between unit vectors along the last axis."""
    return np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0))


def matrix_from_wxyz(quaternion: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from unit quaternions (..., 4) in (w, x, y, z) order, the
    order label rows store."""
    q = np.asarray(quaternion, dtype=np.float64)
    flat = q.reshape(-1, 4)[:, [1, 2, 3, 0]]
    return Rotation.from_quat(flat).as_matrix().reshape(*q.shape[:-1], 3, 3)


def xyzw_from_matrix(rotation: np.ndarray) -> list[float]:
    """The (x, y, z, w) quaternion of one rotation matrix (3, 3), the order pybullet takes."""
    return [float(v) for v in Rotation.from_matrix(rotation).as_quat()]
