"""Where a scene stands: the support's boxes, the top objects stand on, the region and the
free height above it (SPEC §9, §10).

World frame as SPEC §0. Boxes are ``(B, 2, 3)`` float64 min and max corners, metres: the open
table is one box 0.1 m thick under its top; a furniture unit (:mod:`workers.scenes.furniture`) is
its own boxes, its region centred on world x = y = 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from gpnet_datagen.schemas.config import SceneConfig
from gpnet_datagen.schemas.scenes import OPEN_TABLE_THICKNESS


@dataclass(frozen=True)
class Site:
    """Where a scene stands: the support's static boxes (B, 2, 3) world min/max corners, the
    top objects stand on (``top``), the region (``centre`` (2,), ``size`` (2,)), the height
    an object's top may reach above ``top`` (``space``, inf when open above), the height
    ``rest`` the objects' stable poses rest on, and the ``footprint`` (2, 2) world x, y min /
    max corners of the face they stand on (the table's top, the unit's board)."""

    boxes: np.ndarray
    top: float
    centre: np.ndarray
    size: np.ndarray
    space: float
    rest: float
    footprint: np.ndarray

    def lift(self, z: float) -> float:
        """A resting height ``z`` of the stable poses moved onto this site's top."""
        return z if self.top == self.rest else z - self.rest + self.top


def site_of(
    config: SceneConfig,
    table_z: float,
    support: Any = None,
    margin: float = 0.0,
    table_size: tuple[float, float] = (2.0, 2.0),
) -> Site:
    """The open table (``support`` None, or the open table's unit, which has no boxes) as a
    slab of ``table_size`` (x, y) at ``table_z``, 0.1 m thick, its region centred on
    ``config.region_center``; or a furniture unit (:class:`workers.scenes.furniture.Unit`: its
    boxes, surface and region, centred on world x = y = 0), objects keeping ``margin`` below the
    board above."""
    if support is None or not len(support.boxes):
        centre = np.asarray(config.region_center, dtype=np.float64)
        hx, hy = table_size[0] / 2.0, table_size[1] / 2.0
        table = np.array([[[-hx, -hy, table_z - OPEN_TABLE_THICKNESS], [hx, hy, table_z]]])
        size = np.asarray(config.region_size)
        return Site(table, table_z, centre, size, np.inf, table_z, table[0, :, :2])
    boxes = np.asarray(support.boxes, dtype=np.float64)
    top = float(support.surface_z)
    return Site(
        boxes=boxes,
        top=top,
        centre=np.zeros(2),
        size=np.minimum(np.asarray(support.region_size), np.asarray(config.region_size)),
        space=float(support.headroom) - margin,
        rest=table_z,
        footprint=_standing_face(boxes, top),
    )


def _standing_face(boxes: np.ndarray, top: float) -> np.ndarray:
    """(2, 2) x, y min / max corners of the box of ``boxes`` (B, 2, 3) whose top is ``top``
    under the region's centre (world x = y = 0): the board a unit's objects stand on."""
    under = (
        np.isclose(boxes[:, 1, 2], top, atol=1e-9)
        & np.all(boxes[:, 0, :2] <= 0.0, axis=1)
        & np.all(boxes[:, 1, :2] >= 0.0, axis=1)
    )
    if not under.any():
        raise ValueError(f"no box of the unit has its top at {top} m under the region's centre")
    return boxes[int(np.argmax(under)), :, :2]
