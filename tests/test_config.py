import pytest
from pydantic import ValidationError

from gpnet_datagen.schemas import AnnotationConfig


def test_defaults_are_the_spec_numbers():
    c = AnnotationConfig()
    assert (c.mesh.width_min, c.mesh.width_max) == (0.06, 0.10)
    assert (c.mesh.scale_factor_min, c.mesh.scale_factor_max) == (1e-4, 1e2)
    assert (c.stable_poses.min_probability, c.stable_poses.max_poses) == (0.01, 25)
    s = c.sampling
    assert (s.target_grasps, s.axes_per_contact, s.sampling_friction) == (100, 6, 0.5)
    assert (s.search_width, s.min_contact_distance) == (0.12, 0.0005)
    assert (s.points_per_round, s.max_rounds) == (50, 6)
    f = c.force_closure
    assert f.num_draws == 25 and f.quality_threshold == 0.5
    assert f.grasp_translation_sigma == f.object_translation_sigma == 0.001
    assert f.grasp_rotation_sigma == f.object_rotation_sigma == 0.001
    assert f.friction_mean == 0.4 and f.friction_sigma == pytest.approx(0.316, abs=1e-3)
    g = c.gripper
    assert g.opening == 0.08 and g.finger_size == (0.010, 0.020, 0.050)
    assert g.fingertip_depth == 0.010 and g.palm_size == (0.100, 0.040, 0.030)
    assert g.approach_distance == 0.10 and g.num_hinge_steps == 24
    assert c.table.top_z == 0.0


def test_unknown_key_names_the_field():
    with pytest.raises(ValidationError, match="grasp_cout"):
        AnnotationConfig.model_validate({"sampling": {"grasp_cout": 3}})


@pytest.mark.parametrize(
    ("data", "field"),
    [
        ({"sampling": {"target_grasps": -1}}, "target_grasps"),
        ({"mesh": {"width_min": 0.2}}, "width_min"),
        ({"force_closure": {"num_draws": "many"}}, "num_draws"),
        ({"gripper": {"hinge_step_deg": 7}}, "hinge_step_deg"),
    ],
)
def test_bad_values_name_the_field(data, field):
    with pytest.raises(ValidationError, match=field):
        AnnotationConfig.model_validate(data)


def test_digest_is_stable_and_sensitive():
    assert AnnotationConfig().digest() == AnnotationConfig().digest()
    other = AnnotationConfig.model_validate({"sampling": {"target_grasps": 99}})
    assert other.digest() != AnnotationConfig().digest()


def test_all_close_agrees_with_numpy_allclose_on_finite_arrays():
    import numpy as np

    from gpnet_datagen.schemas.arrays import all_close

    rng = np.random.default_rng(4)
    for atol in (1e-8, 1e-6, 1e-4):
        for scale in (0.0, 1e-9, 1e-7, 1e-5, 1e-3):
            a = rng.normal(size=(20, 3, 3))
            b = a + rng.normal(size=a.shape) * scale
            assert all_close(a, b, atol=atol) == np.allclose(a, b, atol=atol), (atol, scale)
            assert all_close(a[0, 0, 0], 1.0, atol) == np.allclose(a[0, 0, 0], 1.0, atol=atol)
    a = np.ones(4)
    a[2] = np.nan
    assert not all_close(a, 1.0) and not np.allclose(a, 1.0)
