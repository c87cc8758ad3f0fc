"""Robust force closure against its closed-form law ε ≈ P(μ >= tan θ) (SPEC §4)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from conftest import p_friction_at_least, wedge
from gpnet_datagen.schemas import AnnotationConfig, ForceClosureConfig, MeshConfig, SamplingConfig
from gpnet_datagen.workers import annotate_object
from gpnet_datagen.workers.grasps.antipodal import cone_axes, evaluate_candidates
from gpnet_datagen.workers.grasps.force_closure import (
    draw_perturbations,
    in_force_closure,
    robust_epsilon,
)

DRAWS = 2000
PRECISE = ForceClosureConfig(num_draws=DRAWS)
SAMPLING = SamplingConfig()


def epsilon_of(mesh, centre, axis, config=PRECISE, seed=0):
    rng = np.random.default_rng(seed)
    perturbations = draw_perturbations(config, 1, rng)
    return robust_epsilon(
        mesh,
        np.array([centre]),
        np.array([axis]),
        perturbations,
        np.zeros(1, dtype=int),
        SAMPLING.search_width,
        SAMPLING.min_contact_distance,
    )[0]


def tolerance(p, draws=DRAWS):
    return 4.0 * math.sqrt(max(p * (1 - p), 0.01) / draws) + 0.01


@pytest.mark.parametrize("theta_deg", [3.0, 10.0, 21.0, 30.0, 45.0])
def test_nguyen_test_is_the_friction_cone(theta_deg):
    theta = math.radians(theta_deg)
    contacts = np.array([[-0.03, 0, 0], [0.03, 0, 0]])
    # outward normals leaning by theta away from the contact line
    normals = np.array(
        [[-math.cos(theta), math.sin(theta), 0], [math.cos(theta), 0, math.sin(theta)]]
    )
    mu = np.array([math.tan(theta) - 1e-6, math.tan(theta) + 1e-6])
    result = in_force_closure(contacts[None], normals[None], mu)
    assert bool(result[1]) and not bool(result[0])


def test_cube_grasp_straight_across_has_epsilon_p_mu_positive():
    cube = trimesh.creation.box((0.06, 0.06, 0.06))
    expected = p_friction_at_least(0.0, PRECISE)  # P(μ > 0) = Φ(0.4 / √0.1) ≈ 0.897
    assert expected == pytest.approx(0.897, abs=1e-3)
    eps = epsilon_of(cube, [0.0, 0.005, -0.01], [1.0, 0.0, 0.0])
    assert eps == pytest.approx(expected, abs=tolerance(expected))


@pytest.mark.parametrize("alpha_deg", [5.0, 15.0, 22.0, 30.0])
def test_wedge_epsilon_is_p_mu_at_least_tan_alpha(alpha_deg):
    alpha = math.radians(alpha_deg)
    shape = wedge(alpha)
    expected = p_friction_at_least(math.tan(alpha), PRECISE)
    eps = epsilon_of(shape, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0], seed=int(alpha_deg))
    assert eps == pytest.approx(expected, abs=tolerance(expected))


def test_epsilon_falls_with_the_wedge_angle():
    values = [epsilon_of(wedge(math.radians(a)), [0, 0, 0], [1, 0, 0]) for a in (0, 10, 20, 30, 40)]
    assert all(a > b for a, b in zip(values, values[1:], strict=False))


def test_best_of_six_never_picks_a_lower_epsilon_than_any_candidate():
    shape = wedge(math.radians(18.0))
    rng = np.random.default_rng(3)
    points, face = trimesh.sample.sample_surface(shape, 40, seed=3)
    axes = cone_axes(-shape.face_normals[face], 6, SAMPLING.sampling_friction, rng)
    config = ForceClosureConfig(num_draws=200)
    cands = evaluate_candidates(shape, points, axes, SAMPLING, config, rng)
    best, ok = cands.best()
    assert ok.sum() > 20
    chosen = cands.epsilon[np.arange(len(best)), best]
    masked = np.where(cands.valid, cands.epsilon, -1.0)
    assert np.all(chosen[ok] >= masked[ok].max(axis=1))
    # the pick matters: candidates at one contact differ
    assert np.any(np.ptp(np.where(cands.valid, cands.epsilon, np.nan), axis=1) > 0.1)


def test_sphere_grasps_follow_the_law_at_their_measured_angle():
    config = AnnotationConfig(
        sampling=SamplingConfig(target_grasps=40),
        force_closure=ForceClosureConfig(num_draws=600),
    )
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    record = annotate_object(sphere, config, seed=11)
    contacts = record.grasps.contacts  # object frame: origin at the sphere's centre
    line = record.grasps.axes
    radial = -contacts / np.linalg.norm(contacts, axis=-1, keepdims=True)
    cos = np.minimum(np.sum(radial[:, 0] * line, -1), np.sum(radial[:, 1] * -line, -1))
    beta = np.arccos(np.clip(cos, -1, 1))
    expected = p_friction_at_least(np.tan(beta), config.force_closure)
    assert len(beta) == 40 and np.ptp(beta) > math.radians(10)  # a spread of angles
    err = np.abs(record.grasps.epsilon - expected)
    assert np.all(err <= [tolerance(p, 600) + 0.03 for p in expected])
    assert err.mean() < 0.03


def test_box_wider_than_the_opening_gives_only_negatives_on_that_axis():
    box = trimesh.creation.box((0.09, 0.12, 0.14))
    wide = AnnotationConfig(mesh=MeshConfig(width_min=0.09, width_max=0.09))
    record = annotate_object(box, wide, seed=2)
    along_x = np.abs(record.grasps.axes[:, 0]) > 0.95
    assert along_x.sum() >= 5
    assert not record.hinge.collision_free[:, along_x].any()
    assert not record.hinge.positive[:, along_x].any()
    # the same box scaled under the opening has free, positive grasps on that axis
    narrow = AnnotationConfig(mesh=MeshConfig(width_min=0.06, width_max=0.06))
    small = annotate_object(box, narrow, seed=2)
    along_x = np.abs(small.grasps.axes[:, 0]) > 0.95
    assert small.hinge.positive[:, along_x].any()
