"""Run configuration for per-object annotation (SPEC §1-§5).

Every number of the SPEC is a field here with the SPEC's value as its default; nothing in
``workers/`` hard-codes one. Models are frozen and reject unknown keys, so a typo fails loudly.
"""

from __future__ import annotations

import hashlib
import json
import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from gpnet_datagen.schemas.cross_checks import cross_check


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class MeshConfig(_Frozen):
    """Mesh preparation (SPEC §1)."""

    rescale: Literal["smallest_extent", "none"] = Field(
        "smallest_extent",
        description=(
            "smallest_extent: the oriented bounding box's smallest extent becomes a width drawn "
            "from [width_min, width_max] (SPEC §1, the paper's rule for compact objects); none: "
            "the source keeps its size, source_unit metres per unit (a catalogue of real scans)."
        ),
    )
    source_unit: float = Field(
        1.0, gt=0, description="Metres per source unit where rescale is none (0.001: mm)."
    )
    max_extent: float = Field(
        0.30,
        gt=0,
        description=(
            "An object whose largest extent would exceed this (m) is scaled down to it, and its "
            "record says by how much: about what the nearest view's frame holds (SPEC §1)."
        ),
    )
    width_min: float = Field(0.06, gt=0, description="Lower bound of the drawn object width, m.")
    width_max: float = Field(0.10, gt=0, description="Upper bound of the drawn object width, m.")
    scale_factor_min: float = Field(
        1e-4, gt=0, description="Smallest accepted rescale factor (source units to metres)."
    )
    scale_factor_max: float = Field(
        1e2, gt=0, description="Largest accepted rescale factor (source units to metres)."
    )
    fuse_dilation: float = Field(
        1e-3,
        ge=0,
        lt=0.05,
        description=(
            "Outward offset of each convex piece before the boolean union, as a fraction of "
            "the source's smallest extent. Convex decompositions touch face to face with gaps "
            "of a few 1e-5 of their size; without a small overlap the union leaves them apart."
        ),
    )
    shell_gap: float = Field(
        0.01,
        ge=0,
        description=(
            "Shells that touch, intersect or lie within this fraction of the smallest extent "
            "of each other are one rigid object (SPEC §2a); further apart, multiple_bodies."
        ),
    )
    max_faces: int = Field(
        1_000_000,
        gt=0,
        description="Sources with more faces are refused (bounded time and memory).",
    )
    min_piece_volume: float = Field(
        1e-9,
        ge=0,
        description=(
            "Pieces of a decomposition whose volume is below this fraction of the bounding box "
            "volume are dropped as debris (stray triangles, slivers) before fusing."
        ),
    )
    convex_piece_tolerance: float = Field(
        1e-3,
        ge=0,
        description=(
            "A piece counts as convex (its hull stands for it) when its hull exceeds its volume "
            "by at most this fraction, or, for a piece with holes, when no vertex lies deeper "
            "inside its hull than this fraction of the hull's largest extent (ours)."
        ),
    )

    @cross_check
    def _ranges(self) -> MeshConfig:
        if self.width_min > self.width_max:
            raise ValueError("mesh.width_min must not exceed mesh.width_max")
        if self.scale_factor_min > self.scale_factor_max:
            raise ValueError("mesh.scale_factor_min must not exceed mesh.scale_factor_max")
        return self


class StablePoseConfig(_Frozen):
    """Stable resting poses on the table (SPEC §2)."""

    min_probability: float = Field(
        0.01, ge=0, le=1, description="Poses less probable than this are dropped."
    )
    max_poses: int = Field(25, gt=0, description="At most this many poses, most probable first.")
    settle: bool = Field(
        True, description="Settle each pose in pybullet and drop those that move (SPEC §2a)."
    )
    settle_seconds: float = Field(1.0, gt=0, description="Simulated time of the settle, s.")
    settle_time_step: float = Field(1.0 / 240.0, gt=0, description="Physics time step, s.")
    settle_solver_iterations: int = Field(150, gt=0, description="Bullet solver iterations.")
    settle_friction: float = Field(
        0.4, ge=0, description="Object-table friction of the settle (the labels' mean μ)."
    )
    settle_collision_margin: float = Field(
        1e-4,
        gt=0,
        description="Bullet's padding of the object's convex hull in the settle, m (ours; "
        "its default lifts a resting object about 1 mm, half the translation allowed).",
    )
    max_translation: float = Field(
        0.002, gt=0, description="A pose whose centre of mass moves further than this (m) fails."
    )
    max_rotation_deg: float = Field(
        2.0, gt=0, description="A pose that turns further than this (degrees) fails."
    )


class CollisionConfig(_Frozen):
    """Exact convex pieces that stand in for an object in physics (SPEC §2a): the source's own
    pieces of a convex decomposition, the hull of a near-convex mesh, else CoACD."""

    convex_tolerance: float = Field(
        0.02, ge=0, description="Use the hull when its volume exceeds the mesh's by at most this."
    )
    max_outward_error: float = Field(
        0.003,
        gt=0,
        description=(
            "Pieces may lie at most this far (m) outside the surface where they bridge a "
            "concavity (SPEC §11: the dimples of real scans are 0.5-2.7 mm deep); past it, "
            "the next threshold, else collision_body_inexact. Pieces are never pulled in."
        ),
    )
    coacd_thresholds: tuple[float, ...] = Field(
        (0.03, 0.015),
        min_length=1,
        description=(
            "CoACD concavity thresholds tried in turn until the outward error holds: the "
            "first pass and one finer pass (SPEC §11)."
        ),
    )
    coacd_seconds: float = Field(
        60.0,
        gt=0,
        description="No finer CoACD pass starts once the passes so far took this long, s.",
    )
    error_samples: int = Field(
        2000, gt=0, description="Surface points of the pieces at which the error is measured."
    )


class SamplingConfig(_Frozen):
    """Antipodal grasp sampling, best of k axes per contact (SPEC §3)."""

    target_grasps: int = Field(100, gt=0, description="Grasps per object to aim for.")
    axes_per_contact: int = Field(6, gt=0, description="Candidate closing axes per contact (k).")
    sampling_friction: float = Field(
        0.5, ge=0, description="Friction cone half-angle tangent used to draw candidate axes."
    )
    search_width: float = Field(
        0.12, gt=0, description="Full width from which the jaws close onto the object, m."
    )
    min_contact_distance: float = Field(
        0.0005, ge=0, description="Grasps whose contacts are closer than this are rejected, m."
    )
    jaw_standoff: float = Field(
        0.001,
        ge=0,
        description=(
            "How far outside the sampled contact the first jaw starts when the far contact is "
            "searched, m (so that the sampled point itself is met, not skipped)."
        ),
    )
    points_per_round: int = Field(50, gt=0, description="Surface points drawn per round.")
    max_rounds: int = Field(6, gt=0, description="Rounds of sampling before giving up.")


class ForceClosureConfig(_Frozen):
    """Robust force closure by Monte Carlo (SPEC §4)."""

    num_draws: int = Field(25, gt=0, description="Monte Carlo draws per grasp.")
    grasp_translation_sigma: float = Field(0.001, ge=0, description="Grasp pose noise, m/axis.")
    grasp_rotation_sigma: float = Field(0.001, ge=0, description="Grasp pose noise, rad/axis.")
    object_translation_sigma: float = Field(0.001, ge=0, description="Object pose noise, m/axis.")
    object_rotation_sigma: float = Field(0.001, ge=0, description="Object pose noise, rad/axis.")
    friction_mean: float = Field(0.4, description="Mean of the friction coefficient draw.")
    friction_variance: float = Field(
        0.1,
        ge=0,
        description="Variance of the friction draw (the authors pass 0.1 as a variance).",
    )
    quality_threshold: float = Field(
        0.5, ge=0, le=1, description="A grasp is positive iff epsilon >= this and collision-free."
    )

    @property
    def friction_sigma(self) -> float:
        """Standard deviation of the friction draw."""
        return math.sqrt(self.friction_variance)


class GripperConfig(_Frozen):
    """Parallel gripper as boxes in the grasp frame (SPEC §5); defaults are PAL TIAGo's.

    Grasp frame: origin at the grasp centre, +x the closing axis, +z the approach direction.
    """

    name: str = Field("pal-tiago", description="Label of the gripper model.")
    opening: float = Field(0.08, gt=0, description="Distance between the open fingers, m.")
    finger_size: tuple[float, float, float] = Field(
        (0.010, 0.020, 0.050), description="Finger box extents along grasp x, y, z, m."
    )
    fingertip_depth: float = Field(
        0.010, description="How far the fingertips reach past the grasp centre along +z, m."
    )
    palm_size: tuple[float, float, float] = Field(
        (0.100, 0.040, 0.030), description="Palm box extents along grasp x, y, z, m."
    )
    approach_distance: float = Field(
        0.10, ge=0, description="Length of the approach checked for collisions, along -z, m."
    )
    hinge_step_deg: float = Field(
        15.0, gt=0, le=180, description="Hinge rotation step about the grasp x-axis, degrees."
    )
    clearance: float = Field(
        0.0,
        ge=0,
        description=(
            "An orientation is free only if the swept gripper stays this far (m) from object "
            "and table (every box grown by it on all sides). 0 keeps the paper's labels."
        ),
    )

    @cross_check
    def _positive(self) -> GripperConfig:
        if min(self.finger_size) <= 0 or min(self.palm_size) <= 0:
            raise ValueError("gripper.finger_size and gripper.palm_size must be positive")
        if abs(360.0 / self.hinge_step_deg - round(360.0 / self.hinge_step_deg)) > 1e-9:
            raise ValueError("gripper.hinge_step_deg must divide 360")
        return self

    @property
    def num_hinge_steps(self) -> int:
        """Orientations tested about the grasp axis (24 for 15°)."""
        return round(360.0 / self.hinge_step_deg)


class TableConfig(_Frozen):
    """The table the object rests on (SPEC §5)."""

    top_z: float = Field(
        0.0,
        description="Height of the table's top face in the world frame, m (the authors: -0.005).",
    )


class CameraConfig(_Frozen):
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


class RenderConfig(_Frozen):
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


class SceneConfig(_Frozen):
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
    mode: Literal["arranged", "piled", "mixed"] = Field(
        "arranged",
        description="'arranged': stable poses placed apart; 'piled': dropped into walls; "
        "'mixed': each scene draws one of the two with equal odds.",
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
        return 1 if mode == "arranged" and self.arranged_objects[1] == 1 else 2


class FurnitureConfig(_Frozen):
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


class AnnotationConfig(_Frozen):
    """Everything ``workers.annotate_object`` needs, SPEC §1-§5."""

    mesh: MeshConfig = MeshConfig()
    stable_poses: StablePoseConfig = StablePoseConfig()
    collision: CollisionConfig = CollisionConfig()
    sampling: SamplingConfig = SamplingConfig()
    force_closure: ForceClosureConfig = ForceClosureConfig()
    gripper: GripperConfig = GripperConfig()
    table: TableConfig = TableConfig()

    def digest(self) -> str:
        """SHA-256 of the canonical JSON of this config (stable across runs and machines)."""
        text = json.dumps(self.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


class StorageConfig(_Frozen):
    """How to reach an S3-compatible service (MinIO, Ceph, R2) that holds the store or the
    catalogue. Where the data lives is not part of the dataset: this section is left out of
    the config digest and the run manifest. Credentials are never set here: they come from
    the usual AWS variables or files, on every node."""

    endpoint_url: str | None = Field(
        None, description="Endpoint of an S3-compatible service, e.g. http://minio:9000."
    )
    region: str | None = Field(None, description="Region name, where the service needs one.")

    def options_for(self, url: str) -> dict[str, object]:
        """fsspec storage options for ``url``: the endpoint and region for ``s3://`` URLs,
        nothing for others."""
        if not url.startswith(("s3://", "s3a://")):
            return {}
        client = {"endpoint_url": self.endpoint_url, "region_name": self.region}
        client = {k: v for k, v in client.items() if v is not None}
        return {"client_kwargs": client} if client else {}


class RunConfig(_Frozen):
    """Everything a run needs: per-object annotation, cameras and rendering (the dataset),
    and where its storage service is (not the dataset: excluded from the digest)."""

    annotation: AnnotationConfig = AnnotationConfig()
    cameras: CameraConfig = CameraConfig()
    render: RenderConfig = RenderConfig()
    scenes: SceneConfig = SceneConfig()
    furniture: FurnitureConfig = FurnitureConfig()
    storage: StorageConfig = Field(StorageConfig(), exclude=True)

    def digest(self) -> str:
        """SHA-256 of the canonical JSON of this config."""
        text = json.dumps(self.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()
