"""The ``scenes`` section: how cluttered scenes are composed, settled and viewed (SPEC §9)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from gpnet_datagen.schemas.config.base import FrozenModel
from gpnet_datagen.schemas.cross_checks import cross_check


class SceneConfig(FrozenModel):
    """Cluttered scenes composed from annotated objects (SPEC §9). ``count`` 0: no scenes.

    World frame as SPEC §0: the support's top at ``annotation.table.top_z``; the region is a
    rectangle of that top centred at ``region_center``."""

    count: int = Field(
        0,
        ge=0,
        le=1_000_000,
        description="Scenes per run (datagen run --scenes N); at most a million (20 million "
        "views), so that a mistyped count is refused, not held in the driver's memory.",
    )
    mode: Literal["arranged", "piled", "mixed", "packed", "pile"] = Field(
        "arranged",
        description="'arranged': stable poses placed apart; 'piled': dropped into walls; "
        "'mixed': each scene draws one of the two with equal odds; 'packed' and 'pile': "
        "VGN's scenes as the authors' simulation builds them (packed: standing on a 14 cm "
        "square about the centre, 12 tries, none touching; pile: dropped into walls from "
        "U(1/3, 2/3) of the region).",
    )
    arranged_objects: tuple[int, int] = Field(
        (2, 6), description="Objects of an arranged scene: uniform in [low, high]."
    )
    piled_mean: float = Field(4.0, ge=0, description="Piled scenes: Poisson(mean) + 1 objects.")
    piled_max: int = Field(8, ge=1, description="Piled scenes: at most this many objects.")
    region_size: tuple[float, float] = Field(
        (0.30, 0.30), description="Support region along world x, y, m (the paper's workspace)."
    )
    region_center: tuple[float, float] = Field(
        (0.0, 0.0), description="Centre of the region in world x, y, m."
    )
    erosion: float = Field(0.02, ge=0, description="Arranged origins stay this far inside, m.")
    lift: float = Field(0.002, ge=0, description="Arranged objects start this high above, m.")
    clearance: float = Field(
        0.002, ge=0, description="Arranged: a placement keeps this far from every other, m."
    )
    max_tries: int = Field(100, gt=0, description="Arranged: placement tries per scene.")
    max_object_tries: int = Field(10, gt=0, description="Arranged: tries per object.")
    drop_height: float = Field(
        0.2, gt=0, description="Piled: centre of mass this high above the region centre, m."
    )
    wall_height: float = Field(0.4, gt=0, description="Piled: height of the temporary walls, m.")
    wall_thickness: float = Field(
        0.05, gt=0, description="Piled: thickness of the temporary walls, m (ours)."
    )
    collision_margin: float = Field(
        1e-4,
        gt=0,
        description="Bullet's padding of every convex piece in the settle, m (ours; its default "
        "1 mm leaves settled objects that far above the support and 2 mm apart).",
    )
    density: float = Field(
        500.0, gt=0, description="Objects' density in the settle, kg/m³ (mass = it × volume)."
    )
    object_friction: float = Field(0.4, ge=0, description="Objects' friction in the settle.")
    support_friction: float = Field(1.0, ge=0, description="The support's friction.")
    time_step: float = Field(1.0 / 240.0, gt=0, description="Physics time step, s.")
    solver_iterations: int = Field(150, gt=0, description="Bullet solver iterations.")
    rest_linear_speed: float = Field(
        0.005, gt=0, description="Settled: every object slower than this, m/s."
    )
    rest_angular_speed: float = Field(
        0.1, gt=0, description="Settled: every object turning slower than this, rad/s."
    )
    max_settle_seconds: float = Field(2.0, gt=0, description="Longest settle, simulated s.")
    max_penetration: float = Field(
        0.001, gt=0, description="Settled bodies may overlap by at most this, m; else redrawn."
    )
    max_redraws: int = Field(
        20, ge=0, description="A scene left too small is drawn again at most this many times."
    )
    hull_redraws: int = Field(
        3,
        ge=0,
        description="A draw where an object rests on a bridging face of its own convex hull "
        "(its exact pieces needed, SPEC §11a) places the same objects again, at most this many "
        "times in a scene, before the pieces are made (ours: a draw costs a settle, 0.1-1 "
        "CPU-s; a decomposition 20-140 CPU-s). Counted among max_redraws.",
    )
    max_holds: int = Field(
        3,
        ge=0,
        description="Settles again with the objects that carry another on a bridging face of "
        "their hull held as their exact meshes (SPEC §11a), at most this many times in a draw, "
        "before the unproven objects' pieces (ours: each hold a settle; nesting one ball in a "
        "bowl takes one).",
    )
    views_per_scene: int = Field(20, gt=0, description="Views rendered per scene.")
    lookat_offset: float = Field(
        0.1, ge=0, description="Look-at point within ±this of the region centre in x and y, m."
    )

    @cross_check
    def _ranges(self) -> SceneConfig:
        low, high = self.arranged_objects
        if not 1 <= low <= high:
            raise ValueError("scenes.arranged_objects must be 1 <= low <= high")
        if 2 * self.erosion >= min(self.region_size):
            raise ValueError("scenes.erosion leaves no region")
        return self

    def min_objects(self, mode: str) -> int:
        """A scene of ``mode`` with fewer objects is redrawn: 2, or 1 for an arranged scene
        where arranged scenes hold one object (SPEC §9; a piled scene always needs 2)."""
        alone = mode in ("arranged", "packed") and self.arranged_objects[1] == 1
        return 1 if alone else 2
