"""The ``furniture`` section: the furniture units scenes may stand on, and the robot head that
views them (SPEC §10)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from gpnet_datagen.schemas.config.base import FrozenModel
from gpnet_datagen.schemas.cross_checks import cross_check


class FurnitureConfig(FrozenModel):
    """Furniture units as supports (SPEC §10): parametric, built from boxes, drawn per scene.

    World frame: z = 0 is the floor; a unit's front faces +x, its region is centred on world
    x = y = 0. Ranges are (low, high) of uniform draws unless said otherwise."""

    support: Literal["table", "desk", "sideboard", "shelf", "cabinet", "mixed"] = Field(
        "table",
        description="The support of scenes: the open table (SPEC §5), a unit, or 'mixed' "
        "(each scene draws one of the four units with equal odds).",
    )
    desk_height_mean: float = Field(0.73, gt=0, description="Desk top height, normal mean, m.")
    desk_height_sigma: float = Field(0.05, ge=0, description="Desk top height, normal sigma, m.")
    desk_height_range: tuple[float, float] = Field(
        (0.60, 0.83), description="The desk top height is clipped to this range, m."
    )
    desk_depth: tuple[float, float] = Field((0.45, 0.75), description="Desk depth, m.")
    desk_width: tuple[float, float] = Field((0.8, 1.6), description="Desk width, m.")
    desk_top_thickness: tuple[float, float] = Field(
        (0.020, 0.030), description="Desk top thickness, m."
    )
    leg_size: float = Field(0.05, gt=0, description="Side of a desk leg's square section, m.")
    sideboard_height: tuple[float, float] = Field((0.75, 0.92), description="Height, m.")
    sideboard_depth: tuple[float, float] = Field((0.35, 0.60), description="Depth, m.")
    sideboard_width: tuple[float, float] = Field((0.8, 1.6), description="Width, m.")
    panel_thickness: float = Field(
        0.018, gt=0, description="Side, back and top panels of closed units and shelves, m."
    )
    shelf_depth: tuple[float, float] = Field((0.25, 0.40), description="Shelf depth, m.")
    shelf_width: tuple[float, float] = Field((0.6, 1.2), description="Shelf width, m.")
    cabinet_depth: tuple[float, float] = Field((0.30, 0.60), description="Cabinet depth, m.")
    board_thickness: tuple[float, float] = Field((0.015, 0.040), description="Boards, m.")
    board_pitch: tuple[float, float] = Field(
        (0.225, 0.40), description="Distance from one board's top to the next one's, m."
    )
    boards: tuple[int, int] = Field((3, 6), description="Boards of a shelf, uniform integer.")
    lowest_board: tuple[float, float] = Field(
        (0.05, 0.10), description="Height of the lowest board's top above the floor, m."
    )
    headroom: float = Field(
        0.02, ge=0, description="An object's settled top stays this far below the board above, m."
    )
    wrist_size: tuple[float, float, float] = Field(
        (0.06, 0.06, 0.12),
        description="Wrist proxy behind the palm along -z (grasp x, y, z extents), m; checked "
        "against the unit's boxes.",
    )
    camera_height: tuple[float, float] = Field(
        (1.0, 1.5), description="Robot head height above the floor, m."
    )
    camera_azimuth_deg: float = Field(
        70.0, ge=0, le=90, description="Head within ±this of the unit's front normal, degrees."
    )
    camera_tries: int = Field(
        200, gt=0, description="Head cameras drawn before a view gives up (inside or blocked)."
    )
    unit_draws: int = Field(
        20,
        gt=0,
        description="Units drawn before a scene gives up on its support (ours: about 1 in 300 "
        "cabinets has no visible board).",
    )
    floor_size: tuple[float, float] = Field(
        (6.0, 6.0), description="Extent of the floor rendered around a unit (x, y), m."
    )
    board_visible_fraction: float = Field(
        0.05,
        ge=0,
        lt=1,
        description="A board counts as seen (SPEC §10: an unseen board is not used) when more "
        "than this fraction of camera_tries head draws sees its region centre; a board seen "
        "from a sliver of positions would leave its views without a camera.",
    )

    @cross_check
    def _ranges(self) -> FurnitureConfig:
        for name in (
            "desk_height_range",
            "desk_depth",
            "desk_width",
            "desk_top_thickness",
            "sideboard_height",
            "sideboard_depth",
            "sideboard_width",
            "shelf_depth",
            "shelf_width",
            "cabinet_depth",
            "board_thickness",
            "board_pitch",
            "boards",
            "lowest_board",
            "camera_height",
        ):
            low, high = getattr(self, name)
            if not 0 < low <= high:
                raise ValueError(f"furniture.{name} must be 0 < low <= high")
        return self
