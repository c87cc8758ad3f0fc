"""Checks for numpy arrays carried by pydantic records: shape, dtype and range."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def check_array(
    value: object,
    name: str,
    shape: Sequence[int | None],
    dtype: type | np.dtype,
    *,
    finite: bool = False,
    low: float | None = None,
    high: float | None = None,
) -> np.ndarray:
    """Return ``value`` as a read-only array of ``dtype``, or raise ``ValueError`` naming it.

    ``shape`` holds one entry per axis; ``None`` admits any length. ``low``/``high`` bound every
    element (inclusive), NaN elements excepted unless ``finite`` is set.
    """
    array = np.asarray(value)
    target = np.dtype(dtype)
    converted = array.dtype != target
    if converted:
        if array.size and not np.can_cast(array.dtype, target, casting="same_kind"):
            raise ValueError(f"{name}: dtype {array.dtype} cannot be stored as {target}")
        array = array.astype(target)  # a fresh array of its own: frozen below, not copied
    if array.ndim != len(shape) or any(
        want is not None and got != want for got, want in zip(array.shape, shape, strict=True)
    ):
        raise ValueError(f"{name}: shape {array.shape} does not match {tuple(shape)}")
    if finite and array.dtype.kind == "f":
        finite_bounds(array, name, low, high)
    else:
        if low is not None and np.any(array < low):
            raise ValueError(f"{name}: values below {low}")
        if high is not None and np.any(array > high):
            raise ValueError(f"{name}: values above {high}")
    if converted:
        array.flags.writeable = False
    elif array.flags.writeable or array.base is not None:  # freeze a copy, never the caller's
        array = array.copy()
        array.flags.writeable = False
    return array


def finite_bounds(
    array: np.ndarray, name: str, low: float | None = None, high: float | None = None
) -> tuple[float, float]:
    """The least and the largest element of a float ``array`` ((inf, -inf) when empty), or
    ``ValueError`` naming it where an element is NaN or infinite, or out of ``low``/``high``
    (inclusive). Min and max carry any NaN or infinity and bound every element: two passes,
    no temporaries (these checks run on every image)."""
    if not array.size:
        return np.inf, -np.inf
    least, most = array.min(), array.max()
    if not (np.isfinite(least) and np.isfinite(most)):
        raise ValueError(f"{name}: contains non-finite values")
    if low is not None and least < low:
        raise ValueError(f"{name}: values below {low}")
    if high is not None and most > high:
        raise ValueError(f"{name}: values above {high}")
    return float(least), float(most)


def all_close(a: np.ndarray, b: np.ndarray | float | list, atol: float = 1e-8) -> bool:
    """``np.allclose(a, b, rtol=1e-5, atol=atol)`` for finite arrays (a NaN is never close),
    without its general machinery: these checks run on every view."""
    a, b = np.asarray(a), np.asarray(b)
    return bool(np.all(np.abs(a - b) <= atol + 1e-5 * np.abs(b)))


def floats_close(a: Sequence[float], b: Sequence[float], atol: float = 1e-8) -> bool:
    """:func:`all_close` of two short sequences of finite Python floats, without numpy."""
    return all(abs(x - y) <= atol + 1e-5 * abs(y) for x, y in zip(a, b, strict=True))


def check_rigid_transforms(value: np.ndarray, name: str, atol: float = 1e-6) -> None:
    """Raise ``ValueError`` unless every ``(..., 4, 4)`` matrix is a proper rigid transform
    (finite: :func:`check_array` with ``finite`` first)."""
    if value.shape == (4, 4):  # one pose a view: in Python floats, a tenth of numpy's calls
        _check_rigid_transform(value.tolist(), name, atol)
        return
    rotation = value[..., :3, :3]
    eye = np.eye(3)
    if not all_close(np.swapaxes(rotation, -1, -2) @ rotation, eye, atol=atol):
        raise ValueError(f"{name}: rotation part is not orthonormal")
    if not all_close(np.linalg.det(rotation), 1.0, atol=atol):
        raise ValueError(f"{name}: rotation part is not right-handed")
    if not all_close(value[..., 3, :], [0.0, 0.0, 0.0, 1.0]):
        raise ValueError(f"{name}: last row is not (0, 0, 0, 1)")


def _check_rigid_transform(m: list[list[float]], name: str, atol: float) -> None:
    """:func:`check_rigid_transforms` of one (4, 4) matrix given as nested lists, with the
    same tolerances as :func:`all_close`."""
    r = [row[:3] for row in m[:3]]
    for i in range(3):
        for j in range(3):
            dot = r[0][i] * r[0][j] + r[1][i] * r[1][j] + r[2][i] * r[2][j]  # (R^T R)_ij
            want = 1.0 if i == j else 0.0
            if not abs(dot - want) <= atol + 1e-5 * want:
                raise ValueError(f"{name}: rotation part is not orthonormal")
    det = (
        r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
        - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
        + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0])
    )
    if not abs(det - 1.0) <= atol + 1e-5:
        raise ValueError(f"{name}: rotation part is not right-handed")
    if not floats_close(m[3], (0.0, 0.0, 0.0, 1.0)):
        raise ValueError(f"{name}: last row is not (0, 0, 0, 1)")
