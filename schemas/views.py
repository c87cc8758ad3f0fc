"""Records of one rendered view and its sparse label rows (SPEC §6-§7), validated.

Camera frame: OpenCV (+z along the optical axis, +x right, +y down); pixels (u, v) are
(column, row), the centre of pixel (u, v) at those coordinates.
"""

from __future__ import annotations

import math
from itertools import chain
from typing import Any

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationInfo, field_validator

from gpnet_datagen.schemas.arrays import (
    check_array,
    check_rigid_transforms,
    finite_bounds,
    floats_close,
)
from gpnet_datagen.schemas.cross_checks import cross_check

_RECORD = ConfigDict(extra="forbid", frozen=True, arbitrary_types_allowed=True)

_ROW_FIELDS: dict[str, tuple[tuple[int | None, ...], type]] = {
    "uv": ((None, 2), np.int32),
    "q": ((None,), np.uint8),
    "epsilon": ((None,), np.float32),
    "collision_free": ((None,), np.bool_),
    "quaternion": ((None, 4), np.float32),
    "width": ((None,), np.float32),
    "contact_depth": ((None,), np.float32),
    "grasp_id": ((None,), np.int32),
    "object_index": ((None,), np.int32),
    "tcp_uv": ((None, 2), np.float32),
    "tcp_depth": ((None,), np.float32),
}


class LabelRows(BaseModel):
    """One row per labelled pixel (at most one grasp a pixel), sorted by (v, u).

    uv : (R, 2) int32 pixel of the visible contact; q : (R,) uint8 in {0, 1};
    epsilon : (R,) float32 in [0, 1]; collision_free : (R,) bool;
    quaternion : (R, 4) float32 (w, x, y, z), unit, w >= 0, grasp frame in the camera frame
    (x from the visible contact to the other, z the approach);
    width : (R,) float32 > 0, metres between the contacts; contact_depth : (R,) float32,
    camera z of the visible contact; grasp_id : (R,) int32 row of its object's grasp table;
    object_index : (R,) int32 >= 1, the instance of the row's object (1 in a single-object view);
    tcp_uv : (R, 2) float32 and tcp_depth : (R,) float32, the grasp centre's pixel and depth.
    """

    model_config = _RECORD
    uv: Any
    q: Any
    epsilon: Any
    collision_free: Any
    quaternion: Any
    width: Any
    contact_depth: Any
    grasp_id: Any
    object_index: Any
    tcp_uv: Any
    tcp_depth: Any

    @field_validator(*_ROW_FIELDS)
    @classmethod
    def _arrays(cls, v: Any, info: ValidationInfo) -> np.ndarray:
        name = str(info.field_name)
        shape, dtype = _ROW_FIELDS[name]
        return check_array(v, f"labels.{name}", shape, dtype, finite=True)

    @cross_check
    def _rows(self) -> LabelRows:
        n = len(self.uv)
        for name in _ROW_FIELDS:
            if len(getattr(self, name)) != n:
                raise ValueError(f"labels.{name}: {len(getattr(self, name))} rows, not {n}")
        if not n:
            return self
        # array methods, a call each: these checks run on every view
        if self.q.max() > 1:
            raise ValueError("labels.q: values must be 0 or 1")
        if self.epsilon.min() < 0 or self.epsilon.max() > 1:
            raise ValueError("labels.epsilon: values must lie in [0, 1]")
        if (self.q > self.collision_free).any():
            raise ValueError("labels.q: a positive row must be collision-free")
        norm = np.sqrt(np.einsum("ij,ij->i", self.quaternion, self.quaternion))
        if not np.abs(norm - 1.0).max() <= 1e-4 + 1e-5:  # all_close(norm, 1, atol=1e-4)
            raise ValueError("labels.quaternion: not unit")
        if self.quaternion[:, 0].min() < 0:
            raise ValueError("labels.quaternion: w must be >= 0")
        if self.object_index.min() < 1:
            raise ValueError("labels.object_index: instances start at 1")
        if self.grasp_id.min() < 0:
            raise ValueError("labels.grasp_id: rows of a grasp table start at 0")
        if self.width.min() <= 0 or self.contact_depth.min() <= 0:
            raise ValueError("labels.width and labels.contact_depth must be > 0")
        keys = self.uv[:, 1].astype(np.int64) * (1 << 20) + self.uv[:, 0]
        if n > 1 and (keys[1:] <= keys[:-1]).any():
            raise ValueError("labels.uv: rows must be sorted by (v, u), one per pixel")
        return self

    def __len__(self) -> int:
        return len(self.uv)


class ViewRecord(BaseModel):
    """One rendered view: of an object in one stable pose, or of a scene (SPEC §9).

    depth : (H, W) float32, metres along the optical axis, 0 where nothing was hit
    instance : (H, W) uint16, 0 where no object is the nearest surface (table, support,
        nothing), k where the scene's k-th object is; a single object's pixels are 1
    intrinsics : (3, 3) float64 pinhole matrix; T_world_camera : (4, 4) float64

    ``group_id`` names the scene group the view is written to: the object's, for its views in
    its stable poses (``pose_index``, also its scene there: ``scene_index``), or the clutter
    scene's (``scene_index`` and ``pose_index`` 0).
    """

    model_config = _RECORD
    group_id: str
    scene_index: int = Field(0, ge=0, description="The view's scene in its group.")
    pose_index: int = Field(ge=0)
    view_index: int = Field(ge=0)
    depth: Any
    instance: Any
    intrinsics: Any
    T_world_camera: Any
    labels: LabelRows
    depth_rule_dropped: int = Field(
        0, ge=0, description="Contacts dropped because the pixel shows a surface behind them."
    )
    _depth_bounds: tuple[float, float] | None = PrivateAttr(None)

    @field_validator("depth")
    @classmethod
    def _depth(cls, v: Any) -> np.ndarray:
        # finite and >= 0: checked with the instance map, from the same two passes
        return check_array(v, "depth", (None, None), np.float32)

    @field_validator("instance")
    @classmethod
    def _instance(cls, v: Any) -> np.ndarray:
        return check_array(v, "instance", (None, None), np.uint16)

    @field_validator("intrinsics")
    @classmethod
    def _intrinsics(cls, v: Any) -> np.ndarray:
        k = check_array(v, "intrinsics", (3, 3), np.float64)
        rows = k.tolist()  # Python floats: one view's few checks, finiteness too
        _finite(rows, "intrinsics")
        (fx, _, _), (zero, fy, _), last = rows
        if fx <= 0 or fy <= 0 or zero != 0 or not floats_close(last, (0.0, 0.0, 1.0)):
            raise ValueError("intrinsics: not a pinhole matrix")
        return k

    @field_validator("T_world_camera")
    @classmethod
    def _pose(cls, v: Any) -> np.ndarray:
        t = check_array(v, "T_world_camera", (4, 4), np.float64)
        _finite(t.tolist(), "T_world_camera")
        check_rigid_transforms(t, "T_world_camera")
        return t

    @cross_check
    def _consistent(self) -> ViewRecord:
        h, w = self.depth.shape
        if self.instance.shape != (h, w):
            raise ValueError("instance: shape differs from depth")
        least, most = _depth_bounds(self.depth)
        self._depth_bounds = (least, most)  # found once, here: the writer's encoding reads it
        # an object pixel must have a depth: only a view with pixels of none (sky, or past
        # the table) can break this. The largest instance among those pixels: OpenCV's
        # masked reduction reads the images once, where numpy's masked gather copies first
        if least <= 0:
            no_depth = (self.depth <= 0).view(np.uint8)
            if cv2.minMaxLoc(self.instance, mask=no_depth)[1] > 0:
                raise ValueError("depth: an object pixel has no depth")
        uv = self.labels.uv
        if len(uv):
            # one reduction: a negative coordinate, read unsigned, lies past any image
            u_max, v_max = uv.view(np.uint32).max(axis=0).tolist()
            if u_max >= w or v_max >= h:
                raise ValueError("labels.uv: pixel outside the image")
            shown = self.instance[uv[:, 1], uv[:, 0]]
            if not np.array_equal(shown, self.labels.object_index):
                raise ValueError("labels.uv: a labelled pixel does not show the row's object")
        return self

    @property
    def mask(self) -> np.ndarray:
        """(H, W) bool, the pixels of any object."""
        return self.instance > 0

    @property
    def depth_bounds(self) -> tuple[float, float]:
        """The least and the largest depth, metres ((inf, -inf) for an empty image), as the
        record's validation found them (a record built without it reads the image again)."""
        if self._depth_bounds is None:
            return _depth_bounds(self.depth)
        return self._depth_bounds


_INF_BITS = 0x7F800000  # +inf's bits: a float32 >= +0.0 and finite has bits below them


def _depth_bounds(depth: np.ndarray) -> tuple[float, float]:
    """The least and the largest depth ((inf, -inf) when empty), or ``ValueError`` where one
    is non-finite or below 0 (:func:`schemas.arrays.finite_bounds` with ``low=0``). Read as
    uint32, the finite depths of +0.0 and more are exactly the bit patterns below +inf's, in
    the order of their values: two integer reductions, about half numpy's float min and max.
    Anything else (-0.0 included, which is 0) takes the float rule."""
    if not depth.size:
        return np.inf, -np.inf
    bits = depth.view(np.uint32)
    high = bits.max()
    if high >= _INF_BITS:
        return finite_bounds(depth, "depth", low=0)
    # ordered as their values for floats >= +0.0: the bits' bounds are the depths'
    least, most = np.array([bits.min(), high], np.uint32).view(np.float32).tolist()
    return least, most


def _finite(rows: list[list[float]], name: str) -> None:
    """``ValueError`` naming ``name`` unless every float of a small matrix's rows is finite
    (as :func:`schemas.arrays.finite_bounds` words it): in Python, a view's two matrices
    cost less so than numpy's two reductions each."""
    if not all(map(math.isfinite, chain.from_iterable(rows))):
        raise ValueError(f"{name}: contains non-finite values")
