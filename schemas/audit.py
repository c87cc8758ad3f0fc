"""Physics audit of stored labels: its settings and its results.

The audit replays sampled label rows as lift tests in pybullet (``workers.physics.lift``). Its
settings do not change a dataset, so they are not part of :class:`schemas.config.RunConfig`; the
gripper's geometry and the table come from the store's own run config.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

STRATA = ("positive", "free_negative", "colliding_negative")
Stratum = Literal["positive", "free_negative", "colliding_negative"]
Outcome = Literal[
    "lifted", "unstable_pose", "pregrasp_contact", "approach_contact", "dropped", "not_lifted"
]
OUTCOMES: dict[str, str] = {
    "lifted": "the object rose with the gripper, held by both fingers: success",
    "unstable_pose": "the object moved on its own before the grasp: not judged",
    "pregrasp_contact": "the open gripper touched object or table at the pre-grasp",
    "approach_contact": "touched the object on the approach (fail_on_approach_contact)",
    "dropped": "a finger still touches it, but the object did not rise enough",
    "not_lifted": "no finger holds the object at the end",
}


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class AuditConfig(_Frozen):
    """Lift-test physics. Defaults give a light object and the SPEC's mean friction."""

    object_mass: float = Field(
        0.1,
        gt=0,
        description=(
            "Mass of the object, kg, at its centre of mass (Bullet takes the inertia from the "
            "bounding box of the pieces)."
        ),
    )
    friction: Annotated[float, Field(ge=0)] | Literal["sampled"] = Field(
        0.4,
        description=(
            "Coulomb friction between object and fingers, and between object and table "
            "(SPEC §4's mean μ, so that physics and labels assume the same contact). "
            "'sampled': each trial draws it from the labels' own distribution (the store's "
            "force_closure.friction_mean and friction_sigma, clipped at 0), so that a "
            "collision-free row should lift about as often as its ε says."
        ),
    )
    torsional_friction: float = Field(
        0.003,
        ge=0,
        description=(
            "Soft-finger torsional friction, m: the largest torque about the contact normal "
            "is this times the normal force (SPEC §4 assumes soft fingers; a 3 mm pad)."
        ),
    )
    grip_force: float = Field(20.0, gt=0, description="Largest closing force per finger, N.")
    fail_on_approach_contact: bool = Field(
        False,
        description=(
            "Also fail a trial whose gripper touches the object between pre-grasp and grasp "
            "(VGN's protocol); by default such contact is only counted."
        ),
    )
    settle_time: float = Field(
        0.5, ge=0, description="The object rests alone on the table this long first, s."
    )
    settle_tolerance: float = Field(
        0.005,
        gt=0,
        description="A pose whose object moves more than this while settling is not judged, m.",
    )
    settle_turn_deg: float = Field(
        5.0,
        gt=0,
        description="A pose whose object turns more than this while settling is not judged, °.",
    )
    squeeze_time: float = Field(
        0.25, ge=0, description="Time the fingers keep squeezing after they could have closed, s."
    )
    gripper_mass: float = Field(0.5, gt=0, description="Mass of the palm, kg.")
    finger_mass: float = Field(0.05, gt=0, description="Mass of each finger, kg.")
    arm_force: float = Field(
        200.0, gt=0, description="Largest force the arm applies to move the palm, N."
    )
    pregrasp_distance: float = Field(
        0.05, gt=0, description="Pre-grasp stand-off back along the approach (-z), m."
    )
    retreat_front: float = Field(
        0.2,
        ge=0,
        le=1,
        description="Under a board, a grasp whose retreat (the approach reversed) points out of "
        "the unit's front (+x) by more than this cosine retreats until the object clears it.",
    )
    retreat_max: float = Field(1.0, gt=0, description="The longest retreat from under a board, m.")
    lift_height: float = Field(0.10, gt=0, description="Height of the lift, world +z, m.")
    speed: float = Field(0.1, gt=0, description="Speed of approach, closing and lift, m/s.")
    hold_time: float = Field(0.5, ge=0, description="Time held after the lift, s.")
    success_rise: float = Field(
        0.5,
        gt=0,
        le=1,
        description=(
            "Success iff the object's centre of mass rose by at least this fraction of the "
            "lift and it still touches both fingers."
        ),
    )
    time_step: float = Field(1.0 / 240.0, gt=0, le=0.01, description="Simulation step, s.")
    solver_iterations: int = Field(100, gt=0, description="Constraint solver iterations.")
    collision_margin: float = Field(
        0.0003,
        ge=0,
        description=(
            "Bullet's collision margin of the object's and a hand's mesh hulls, m. Bullet pads a "
            "hull made from a mesh by 1 mm unless told otherwise, so a finger that clears the "
            "surface by less (as the labels allow with gripper.clearance 0) would touch it; "
            "0.3 mm keeps contacts steady (an object dropped 5 mm settles) and the hulls within "
            "0.3 mm of those the labels were checked against."
        ),
    )


class Trial(_Frozen):
    """One audited label row and what the lift test made of it."""

    object_id: str
    view: int = Field(ge=0, description="View number within the object (or the scene).")
    row: int = Field(ge=0, description="Row number within the view.")
    grasp_id: int = Field(ge=0, description="The row's grasp in the object's grasp table.")
    pose_index: int = Field(ge=0, description="The view's stable pose (0 in a scene).")
    scene_id: str | None = Field(None, description="The scene of the row; None: a lone object.")
    object_index: int = Field(1, ge=1, description="The row's object's instance in its view.")
    stratum: Stratum
    epsilon: float = Field(ge=0, le=1, description="The row's robust force closure.")
    outcome: Outcome = Field(description="See schemas.audit.OUTCOMES.")
    success: bool = Field(description="outcome == 'lifted'.")
    rise: float = Field(description="Rise of the object's centre of mass, m.")
    approach_contact: bool = Field(
        description="The gripper touched the object on its way from pre-grasp to grasp."
    )
    turn_deg: float = Field(
        ge=0, description="Turn of the object in the gripper during lift and hold, degrees."
    )
    friction: float = Field(0.4, ge=0, description="The object's friction in this trial.")


class StratumResult(_Frozen):
    """Success rate of one stratum with its Wilson 95 % interval."""

    stratum: Stratum
    trials: int = Field(ge=0, description="Rows of this stratum tested.")
    judged: int = Field(ge=0, description="Trials whose object held its pose on its own.")
    successes: int = Field(ge=0, description="Judged trials that lifted the object.")
    rate: float | None = Field(description="successes / judged; None when none was judged.")
    ci_low: float | None = Field(description="Lower end of the Wilson 95 % interval.")
    ci_high: float | None = Field(description="Upper end of the Wilson 95 % interval.")
    approach_contacts: int = Field(
        ge=0, description="Trials whose gripper touched the object on the approach."
    )
    outcomes: dict[str, int] = Field(description="Trials per outcome.")


class CalibrationBin(_Frozen):
    """Success of the collision-free trials whose ε lies in [low, high)."""

    low: float = Field(ge=0, le=1)
    high: float = Field(ge=0, le=1)
    trials: int = Field(ge=0, description="Judged collision-free trials in the bin.")
    successes: int = Field(ge=0)
    rate: float | None = Field(description="successes / trials; None for an empty bin.")
    mean_epsilon: float | None = Field(None, description="Mean ε of the bin's trials.")


class AuditReport(_Frozen):
    """Everything ``datagen audit`` prints and writes."""

    store: str
    config_digest: str = Field(description="Digest of the store's run config.")
    seed: int
    sample: int = Field(ge=0, description="Rows asked for, split evenly over the strata.")
    audit: AuditConfig
    strata: list[StratumResult]
    calibration: list[CalibrationBin] = Field(
        description="Success against ε, collision-free trials only (10 bins, the last closed)."
    )
    trials: list[Trial]
    collision_models: dict[str, str] = Field(
        description="Per audited object, how its exact convex pieces were made "
        "(workers.grasps.collision); collision_body_inexact where a run deferred them and no "
        "decomposition holds the bound (that object's rows are not replayed)."
    )
    calibration_error: float | None = Field(
        None,
        description=(
            "Mean over the judged collision-free trials of |lift rate - mean ε| of their ε "
            "bin (bins weighted by trials); None without such trials."
        ),
    )
    unstable_poses: int = Field(
        0, ge=0, description="Trials whose object did not hold its stored pose (not judged)."
    )
    seconds: float = Field(ge=0)
