"""The ``annotation`` section: what preparing and annotating one object needs (SPEC §1-§5):
the mesh, its stable poses and collision bodies, grasp sampling, force closure, the gripper
and the table, in that order."""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field

from gpnet_datagen.schemas.config.base import FrozenModel, canonical_digest
from gpnet_datagen.schemas.config.gripper import GripperConfig
from gpnet_datagen.schemas.cross_checks import cross_check


class MeshConfig(FrozenModel):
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


class StablePoseConfig(FrozenModel):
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


class CollisionConfig(FrozenModel):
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


class SamplingConfig(FrozenModel):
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


class ForceClosureConfig(FrozenModel):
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


class TableConfig(FrozenModel):
    """The table the object rests on (SPEC §5)."""

    top_z: float = Field(
        0.0,
        description="Height of the table's top face in the world frame, m (the authors: -0.005).",
    )


class AnnotationConfig(FrozenModel):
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
        return canonical_digest(self)
