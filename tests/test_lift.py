"""Lift tests in pybullet on hand-built grasps whose outcome is known (cube, cylinder, sphere)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from gpnet_datagen.schemas.audit import AuditConfig
from gpnet_datagen.schemas.config import GripperConfig, TableConfig
from gpnet_datagen.workers.physics.lift import LiftSimulator

AUDIT = AuditConfig()


def grasp(centre, closing=(1.0, 0.0, 0.0), approach=(0.0, 0.0, -1.0)) -> np.ndarray:
    """T_world_grasp: x the closing axis, z the approach direction."""
    x, z = np.asarray(closing, float), np.asarray(approach, float)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, centre
    return T


def resting(height: float, rotation: np.ndarray | None = None) -> np.ndarray:
    """T_world_object with the centre of mass ``height`` above the table."""
    T = np.eye(4)
    if rotation is not None:
        T[:3, :3] = rotation
    T[2, 3] = height
    return T


def simulate(mesh: trimesh.Trimesh, T_world_object, T_world_grasp, config=AUDIT):
    mesh = mesh.copy()
    mesh.apply_translation(-mesh.center_mass)
    with LiftSimulator(
        [np.asarray(mesh.convex_hull.vertices)], GripperConfig(), TableConfig(), config
    ) as simulator:
        return simulator.run(T_world_object, T_world_grasp)


CUBE = trimesh.creation.box((0.05, 0.05, 0.05))
BIG_CUBE = trimesh.creation.box((0.10, 0.10, 0.10))
CYLINDER = trimesh.creation.cylinder(radius=0.025, height=0.08, sections=48)
LONG_CYLINDER = trimesh.creation.cylinder(radius=0.025, height=0.12, sections=48)
SPHERE = trimesh.creation.icosphere(subdivisions=4, radius=0.03)
LYING = trimesh.transformations.rotation_matrix(np.pi / 2, (0, 1, 0))[:3, :3]


@pytest.mark.parametrize(
    ("name", "mesh", "T_object", "T_grasp"),
    [
        ("cube, top-down through the centre", CUBE, resting(0.025), grasp((0, 0, 0.025))),
        (
            "cube, from the side",
            CUBE,
            resting(0.025),
            grasp((0, 0, 0.025), approach=(0, 1, 0)),
        ),
        ("cube, near the top face", CUBE, resting(0.025), grasp((0, 0, 0.045))),
        (
            "standing cylinder, across the diameter",
            CYLINDER,
            resting(0.04),
            grasp((0, 0, 0.06)),
        ),
        (
            "lying cylinder, across the diameter",
            CYLINDER,
            resting(0.025, LYING),
            grasp((0, 0, 0.025), closing=(0, 1, 0)),
        ),
        ("sphere, through the centre", SPHERE, resting(0.03), grasp((0, 0, 0.03))),
    ],
)
def test_good_grasps_lift(name, mesh, T_object, T_grasp):
    result = simulate(mesh, T_object, T_grasp)
    assert result.success, (name, result)
    assert result.rise == pytest.approx(AUDIT.lift_height, abs=0.01)
    assert not result.approach_contact


@pytest.mark.parametrize(
    ("name", "mesh", "T_object", "T_grasp", "outcomes"),
    [
        (
            "cube wider than the opening: the open fingers start inside it",
            BIG_CUBE,
            resting(0.05),
            grasp((0, 0, 0.05)),
            {"pregrasp_contact"},
        ),
        (
            "closing on air beside the cube",
            CUBE,
            resting(0.025),
            grasp((0.1, 0, 0.025)),
            {"dropped", "not_lifted"},
        ),
        (
            "lying cylinder along its 12 cm axis: the fingers land on it",
            LONG_CYLINDER,
            resting(0.025, LYING),
            grasp((0, 0, 0.025)),
            {"dropped", "not_lifted"},
        ),
        (
            "pre-grasp under the table",
            CUBE,
            resting(0.025),
            grasp((0, 0, -0.02), approach=(0, 0, 1)),
            {"pregrasp_contact"},
        ),
        (
            "sphere, closing line 2.5 cm off its centre (contacts 30° outside the cone)",
            SPHERE,
            resting(0.03),
            grasp((0, 0.025, 0.03)),
            {"dropped", "not_lifted"},
        ),
    ],
)
def test_bad_grasps_fail(name, mesh, T_object, T_grasp, outcomes):
    result = simulate(mesh, T_object, T_grasp)
    assert not result.success, (name, result)
    assert result.outcome in outcomes, (name, result)


@pytest.mark.parametrize("mesh", [CUBE, CYLINDER, SPHERE], ids=["cube", "cylinder", "sphere"])
def test_friction_is_what_holds_the_object(mesh):
    """The same centre grasp lifts with the default friction and cannot without friction."""
    height = 0.5 * mesh.extents[2]
    T_object, T_grasp = resting(height), grasp((0, 0, height + 0.01))
    assert simulate(mesh, T_object, T_grasp).success
    slippery = AUDIT.model_copy(update={"friction": 0.0})
    result = simulate(mesh, T_object, T_grasp, slippery)
    assert result.outcome == "not_lifted" and result.rise < 0.01


def test_grip_force_bounds_the_weight_held():
    """2 μ F must carry m g: a 5 kg cube slips from 20 N per finger at μ = 0.4, 1 kg does not."""
    T_object, T_grasp = resting(0.025), grasp((0, 0, 0.025))
    heavy = AUDIT.model_copy(update={"object_mass": 5.0})
    light = AUDIT.model_copy(update={"object_mass": 1.0})
    assert not simulate(CUBE, T_object, T_grasp, heavy).success
    assert simulate(CUBE, T_object, T_grasp, light).success


def test_lift_results_are_deterministic():
    T_object, T_grasp = resting(0.03), grasp((0, 0.012, 0.03))
    assert simulate(SPHERE, T_object, T_grasp) == simulate(SPHERE, T_object, T_grasp)


def test_soft_finger_torsion_keeps_an_off_centre_grasp_level():
    """A 24 cm bar gripped 9 cm off its centre: without torsional friction it swings about the
    closing axis; with the 3 mm soft-finger default (0.12 N m at 20 N) it holds its 0.09 N m."""
    bar = trimesh.creation.box((0.24, 0.03, 0.03))
    T_object, T_grasp = resting(0.015), grasp((0.09, 0, 0.015), closing=(0, 1, 0))
    pivoting = simulate(bar, T_object, T_grasp, AUDIT.model_copy(update={"torsional_friction": 0}))
    held = simulate(bar, T_object, T_grasp)
    assert pivoting.turn_deg > 10 and pivoting.rise < held.rise - 0.02
    assert held.success and held.turn_deg < 2


def test_contact_on_the_approach_is_counted_and_can_fail_the_trial():
    """A finger that lands on the cube's top face on the way down."""
    T_object, T_grasp = resting(0.025), grasp((0.06, 0, 0.025))
    counted = simulate(CUBE, T_object, T_grasp)
    assert counted.approach_contact and not counted.success
    strict = AUDIT.model_copy(update={"fail_on_approach_contact": True})
    assert simulate(CUBE, T_object, T_grasp, strict).outcome == "approach_contact"


def test_concave_objects_are_simulated_as_their_pieces():
    """A finger fits into the inner corner of an L made of two boxes (a compound of two hulls
    loaded from one OBJ); the L's single hull would fill that corner and block it."""
    arm = trimesh.creation.box((0.10, 0.02, 0.04))
    foot = trimesh.creation.box(
        (0.02, 0.08, 0.04), trimesh.transformations.translation_matrix((0.04, 0.05, 0))
    )
    T_object, T_grasp = resting(0.02), grasp((0, 0, 0.02), closing=(0, 1, 0))
    hull = np.asarray(trimesh.util.concatenate([arm, foot]).convex_hull.vertices)
    results = {}
    for name, pieces in (("pieces", [arm.vertices, foot.vertices]), ("hull", [hull])):
        with LiftSimulator(
            [np.asarray(p) for p in pieces], GripperConfig(), TableConfig(), AUDIT
        ) as simulator:
            results[name] = simulator.run(T_object, T_grasp)
    assert results["pieces"].success and not results["pieces"].approach_contact
    assert results["hull"].approach_contact and not results["hull"].success


def test_the_object_settles_before_the_grasp():
    """With the table 5 mm below the pose's z = 0 (the authors' offset) the object drops first
    and the grasp follows it; a box balanced on an edge falls over and is not judged."""
    with LiftSimulator(
        [np.asarray(CUBE.vertices)], GripperConfig(), TableConfig(top_z=-0.005), AUDIT
    ) as simulator:
        result = simulator.run(resting(0.025), grasp((0, 0, 0.025)))
    assert result.success and result.rise == pytest.approx(AUDIT.lift_height, abs=0.005)
    tilted = trimesh.transformations.rotation_matrix(np.radians(30), (0, 1, 0))[:3, :3]
    corners = CUBE.vertices @ tilted.T
    result = simulate(CUBE, resting(-corners[:, 2].min(), tilted), grasp((0, 0, 0.03)))
    assert result.outcome == "unstable_pose" and not result.success
