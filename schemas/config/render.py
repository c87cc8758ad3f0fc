"""The ``render`` section: the depth renderer and when a contact counts as visible (SPEC §6-§7)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from gpnet_datagen.schemas.config.base import FrozenModel
from gpnet_datagen.schemas.cross_checks import cross_check


class RenderConfig(FrozenModel):
    """Depth rendering and label projection (SPEC §6-§7)."""

    renderer: Literal["fast", "tinyrenderer"] = Field(
        "fast",
        description=(
            "'fast': embree rays over the object's projected bounds, the table in closed form; "
            "'tinyrenderer': pybullet's software rasteriser (the reference)."
        ),
    )
    table_size: tuple[float, float] = Field(
        (2.0, 2.0), description="Extent of the table top along world x and y, m, centred at 0."
    )
    near: float = Field(0.05, gt=0, description="Near clipping plane of the rasteriser, m.")
    far: float = Field(10.0, gt=0, description="Far clipping plane of the rasteriser, m.")
    visibility_tolerance: float = Field(
        0.003,
        ge=0,
        description=(
            "A contact is visible when the rendered depth at its pixel is at least its own "
            "depth minus this, m (the surface is sampled at the pixel centre, not the contact)."
        ),
    )

    @cross_check
    def _planes(self) -> RenderConfig:
        if self.near >= self.far:
            raise ValueError("render.near must be below render.far")
        return self
