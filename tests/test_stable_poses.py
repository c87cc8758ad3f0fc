"""Stable poses (SPEC §2) from shapes whose answer is known."""

import numpy as np
import pytest
import trimesh

from gpnet_datagen.schemas import StablePoseConfig
from gpnet_datagen.workers.mesh.stable_poses import stable_poses


def rest(mesh, config=StablePoseConfig(), table_z=0.0):
    mesh = mesh.copy()
    mesh.apply_translation(-mesh.center_mass)
    return mesh, *stable_poses(mesh, config, table_z)


def test_cube_has_six_equally_likely_poses():
    mesh, transforms, p = rest(trimesh.creation.box((0.05, 0.05, 0.05)))
    assert len(p) == 6
    np.testing.assert_allclose(p, 1 / 6, atol=1e-6)
    # the six poses put six different faces down
    down = np.round(transforms[:, 2, :3], 6)  # world z of the object axes
    assert len({tuple(row) for row in down}) == 6


@pytest.mark.parametrize("table_z", [0.0, -0.005])
def test_poses_rest_on_the_table_with_the_centre_of_mass_over_the_origin(table_z):
    mesh, transforms, p = rest(trimesh.creation.box((0.04, 0.06, 0.09)), table_z=table_z)
    for T in transforms:
        world = trimesh.transform_points(mesh.vertices, T)
        assert world[:, 2].min() == pytest.approx(table_z, abs=1e-9)
        np.testing.assert_allclose(T[:2, 3], 0.0, atol=1e-12)  # centre of mass at the origin
    # a box is likeliest to lie on its largest face: its smallest extent (object x) upright
    assert np.abs(transforms[0, 2, :3]).argmax() == 0
    assert p[0] >= p[-1]
    assert np.all(np.diff(p) <= 1e-12)


def test_threshold_and_cap_are_config():
    mesh = trimesh.creation.cylinder(radius=0.03, height=0.02, sections=24)
    _, _, p_all = rest(mesh)
    _, _, p_cap = rest(mesh, StablePoseConfig(max_poses=1))
    assert len(p_cap) == 1 and p_cap[0] == p_all[0]
    assert np.all(p_all >= 0.01)


def test_sphere_still_gets_its_most_probable_pose():
    _, transforms, p = rest(trimesh.creation.icosphere(2, radius=0.04))
    assert len(p) == 1 and 0 < p[0] < 0.01
