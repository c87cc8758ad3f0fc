"""The ``cameras`` section: how the views of an object are drawn, and their intrinsics (SPEC §6)."""

from __future__ import annotations

from pydantic import Field

from gpnet_datagen.schemas.config.base import FrozenModel
from gpnet_datagen.schemas.cross_checks import cross_check


class CameraConfig(FrozenModel):
    """Camera sampling as in VGQ-CNN and the intrinsics of the rendered views (SPEC §6)."""

    views_per_pose: int = Field(20, gt=0, description="Views rendered per stable pose (n).")
    distance_min: float = Field(0.4, gt=0, description="Camera distance to the look-at point, m.")
    distance_max: float = Field(1.1, gt=0, description="Camera distance to the look-at point, m.")
    polar_min_deg: float = Field(0.0, ge=0, lt=90, description="Angle from the table normal.")
    polar_max_deg: float = Field(70.0, ge=0, lt=90, description="Angle from the table normal.")
    azimuth_min_deg: float = Field(0.0, description="Azimuth about the table normal, degrees.")
    azimuth_max_deg: float = Field(360.0, description="Azimuth about the table normal, degrees.")
    lookat_offset: float = Field(
        0.1, ge=0, description="Look-at point within ±this of the object's origin in x and y, m."
    )
    width: int = Field(640, gt=0, description="Image width, pixels.")
    height: int = Field(480, gt=0, description="Image height, pixels.")
    focal_min: float = Field(525.0, gt=0, description="fx = fy lower bound, pixels.")
    focal_max: float = Field(535.0, gt=0, description="fx = fy upper bound, pixels.")
    cx_min: float = Field(318.0, description="Principal point x lower bound, pixels.")
    cx_max: float = Field(322.0, description="Principal point x upper bound, pixels.")
    cy_min: float = Field(238.0, description="Principal point y lower bound, pixels.")
    cy_max: float = Field(242.0, description="Principal point y upper bound, pixels.")

    @cross_check
    def _ranges(self) -> CameraConfig:
        for low, high in (
            ("distance_min", "distance_max"),
            ("polar_min_deg", "polar_max_deg"),
            ("azimuth_min_deg", "azimuth_max_deg"),
            ("focal_min", "focal_max"),
            ("cx_min", "cx_max"),
            ("cy_min", "cy_max"),
        ):
            if getattr(self, low) > getattr(self, high):
                raise ValueError(f"camera.{low} must not exceed camera.{high}")
        return self
