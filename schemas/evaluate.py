"""What ``datagen evaluate`` runs and reports: the paper's simulated grasp trials (SPEC §13).

Trials do not change a dataset, so their settings are not part of
:class:`schemas.config.RunConfig`; the run config they use (preparation, gripper, cameras,
render) is the dataset's, given with ``--config`` as for ``datagen run``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

Policy = Literal["random", "oracle", "labels", "model"]
TrialOutcome = Literal["success", "collision", "missed", "slipped", "no_proposal"]

TRIAL_OUTCOMES: dict[str, str] = {
    "success": "lifted 0.1 m with the hand and still held by both fingers",
    "collision": "the hand met the object or the plane before it closed",
    "missed": "the fingers closed on nothing",
    "slipped": "the fingers held the object, which fell out during the lift",
    "no_proposal": "the policy proposed no grasp on this image",
}


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class TrialConfig(_Frozen):
    """The protocol of SPEC §13 (the paper's §IV-A, VGN's simulation)."""

    trials: int = Field(100, gt=0, description="Trials per object (the paper: 100).")
    workspace_size: tuple[float, float] = Field(
        (0.30, 0.30), description="The workspace on the plane the object lands in, m."
    )
    pregrasp_distance: float = Field(
        0.15, gt=0, description="The hand starts this far back along the grasp's z, m."
    )
    grip_force: float = Field(5.0, gt=0, description="Largest closing force per finger, N.")
    lift_height: float = Field(0.10, gt=0, description="How far the hand lifts, m.")
    success_rise: float = Field(
        0.5,
        gt=0,
        le=1,
        description=(
            "Success: still held by both fingers after the lift, its centre of mass risen by "
            "at least this fraction of the lift (it came up with the hand)."
        ),
    )
    friction: float = Field(
        0.4, ge=0, description="The object's friction (SPEC §4's mean, as the labels assume)."
    )
    object_mass: float = Field(0.1, gt=0, description="Mass of the object, kg.")
    peak_distance: int = Field(
        4, ge=1, description="Non-maximum suppression: proposals stay this many pixels apart."
    )
    threshold: float = Field(0.4, ge=0, le=1, description="Proposals need q above this.")
    max_proposals: int = Field(10, gt=0, description="At most this many proposals an image.")
    noise: bool = Field(True, description="The depth image goes through the Kinect model (§8).")
    drops: int = Field(
        5,
        gt=0,
        description=(
            "Drops a trial may take: an object that does not stay where it settled is dropped "
            "again, up to this many times, before its trials fail."
        ),
    )
    failures_to_stop: int = Field(
        2, gt=0, description="Clutter removal stops after this many failures in a row (VGN: 2)."
    )
    max_rounds: int = Field(30, gt=0, description="Clutter removal stops after this many rounds.")


class TrialResult(_Frozen):
    """One trial: what was proposed and what became of it."""

    object_id: str
    trial: int = Field(ge=0)
    policy: Policy
    outcome: TrialOutcome
    q: float | None = Field(None, description="The executed proposal's q (the policy's score).")
    epsilon: float | None = Field(None, description="The executed row's ε, where it was a row.")
    width: float | None = Field(None, description="The executed proposal's width, m.")
    rise: float = Field(0.0, description="How far the object rose, m.")
    seconds: float = Field(ge=0, description="Wall seconds of the trial, annotation excluded.")


class RateInterval(_Frozen):
    """A success rate with its 95 % Wilson interval."""

    successes: int = Field(ge=0)
    trials: int = Field(ge=0)
    rate: float | None
    low: float | None
    high: float | None


class SceneClearance(_Frozen):
    """One scene's clutter removal."""

    scene_id: str
    objects: int = Field(ge=0, description="Objects the scene was composed with.")
    removed: int = Field(ge=0, description="Objects lifted and removed.")
    attempts: int = Field(ge=0)
    successes: int = Field(ge=0)
    outcomes: list[TrialOutcome]
    seconds: float = Field(ge=0)


class ClutterSummary(_Frozen):
    """Clutter removal over every scene: VGN's success rate and percentage cleared."""

    scenes: int
    success: RateInterval = Field(description="Successful grasps of all attempts.")
    cleared: float = Field(description="Objects removed of all objects, %.")
    per_scene: list[SceneClearance]


class EvaluationReport(_Frozen):
    """Everything ``datagen evaluate --json`` writes."""

    policy: Policy
    seed: int
    trials_per_object: int
    config: TrialConfig
    overall: RateInterval
    per_object: dict[str, RateInterval]
    outcomes: dict[str, int]
    per_decile: list[RateInterval] = Field(
        default_factory=list, description="Policy labels: success by ε decile (0-0.1, ...)."
    )
    failures: dict[str, str] = Field(
        default_factory=dict, description="Objects that could not be annotated, and why."
    )
    seconds_per_trial: float
    trials_per_core_second: float
    results: list[TrialResult]
    clutter: ClutterSummary | None = Field(
        None, description="With --scenes: clutter removal (then results are empty)."
    )
