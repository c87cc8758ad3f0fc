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


def test_one_transform_is_judged_as_a_batch_of_them_is():
    """A single (4, 4) pose is checked in Python floats (a view's pose): it accepts and
    refuses what the batched numpy check does, near each tolerance too."""
    import numpy as np
    from scipy.spatial.transform import Rotation

    from gpnet_datagen.schemas.arrays import check_rigid_transforms

    def verdict(t):
        try:
            check_rigid_transforms(t, "t")
        except ValueError as err:
            return str(err)
        return "ok"

    rng = np.random.default_rng(5)
    seen = set()
    for k in range(400):
        t = np.eye(4)
        t[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        t[:3, 3] = rng.normal(size=3)
        kind, size = k % 4, 10.0 ** rng.uniform(-8, -4)
        if kind == 1:
            t[:3, :3] *= 1 + size  # scaled: orthonormal within 1e-6 or not
        elif kind == 2:
            t[:3, 0] *= -1  # a reflection
        elif kind == 3:
            t[3, rng.integers(4)] += size  # a last row off by up to 1e-4
        one, batch = verdict(t), verdict(t[None].repeat(2, axis=0))
        assert one == batch, (kind, size, one, batch)
        seen.add(one)
    assert len(seen) == 4, seen  # every verdict met: accepted and each of the three refusals


def test_a_records_cross_field_rules_run_once_when_it_is_built():
    """pydantic reruns mode="after" model validators on a built instance handed to another
    model's field; our rules run when a record is built from data, and a built one is taken
    as it is (its arrays read-only, the record frozen)."""
    import importlib
    import inspect
    import pkgutil

    from pydantic import BaseModel, ConfigDict

    from gpnet_datagen.schemas.cross_checks import cross_check

    runs = []

    class Inner(BaseModel):
        model_config = ConfigDict(frozen=True)
        low: int
        high: int

        @cross_check
        def _ordered(self):
            runs.append(self)
            if self.low > self.high:
                raise ValueError("low above high")
            return self

    class Outer(BaseModel):
        inner: Inner

    inner = Inner(low=1, high=2)
    assert len(runs) == 1
    assert Outer(inner=inner).inner is inner and len(runs) == 1
    assert Outer.model_validate({"inner": {"low": 0, "high": 0}}).inner.high == 0
    assert len(runs) == 2
    with pytest.raises(ValidationError, match="low above high"):
        Outer.model_validate({"inner": {"low": 3, "high": 2}})
    with pytest.raises(ValidationError, match="low above high"):
        Inner(low=3, high=2)

    # every record and configuration model of the package declares its rules this way
    schemas = importlib.import_module("gpnet_datagen.schemas")
    names = [m.name for m in pkgutil.walk_packages(schemas.__path__, "gpnet_datagen.schemas.")]
    assert {"gpnet_datagen.schemas.config.annotation", "gpnet_datagen.schemas.views"} <= set(names)
    for name in names:
        module = importlib.import_module(name)
        for _, model in inspect.getmembers(module, inspect.isclass):
            if issubclass(model, BaseModel) and model.__module__ == module.__name__:
                modes = [
                    d.info.mode for d in model.__pydantic_decorators__.model_validators.values()
                ]
                assert "after" not in modes, f"{model.__name__} has a mode='after' validator"


def test_a_view_record_refuses_depth_that_is_not_finite_negative_or_missing_on_an_object():
    import numpy as np

    from gpnet_datagen.schemas.views import _ROW_FIELDS, LabelRows, ViewRecord

    rows = LabelRows(
        **{name: np.zeros((0, *shape[1:]), dtype) for name, (shape, dtype) in _ROW_FIELDS.items()}
    )
    k = np.array([[500.0, 0.0, 3.5], [0.0, 500.0, 2.5], [0.0, 0.0, 1.0]])

    def view(depth, instance):
        return ViewRecord(
            group_id="x",
            pose_index=0,
            view_index=0,
            depth=np.asarray(depth, np.float32),
            instance=np.asarray(instance, np.uint16),
            intrinsics=k,
            T_world_camera=np.eye(4),
            labels=rows,
        )

    depth = np.full((6, 8), 0.5, np.float32)
    instance = np.zeros((6, 8), np.uint16)
    instance[2:4, 3:5] = 1
    assert view(depth, instance).mask.sum() == 4
    sky = depth.copy()
    sky[0] = 0.0  # no return off the object: allowed
    assert view(sky, instance).depth[0].max() == 0
    for bad, message in (
        (np.where(instance > 0, 0.0, depth), "an object pixel has no depth"),
        (np.where(instance > 0, np.nan, depth), "non-finite"),
        (np.where(instance > 0, np.inf, depth), "non-finite"),
        (np.where(instance > 0, -0.1, depth), "values below 0"),
    ):
        with pytest.raises(ValidationError, match=f"depth: .*{message}"):
            view(bad, instance)
    hole = sky.copy()
    hole[2, 3] = 0.0  # one object pixel without depth, beside other pixels without one
    with pytest.raises(ValidationError, match="an object pixel has no depth"):
        view(hole, instance)
    # read as bits, -0.0 is no float >= +0.0: it takes the float rule, which holds it 0
    signed = sky.copy()
    signed[0] = -0.0
    assert view(signed, instance).depth[0].max() == 0
    with pytest.raises(ValidationError, match="depth: .*an object pixel has no depth"):
        view(np.where(instance > 0, -0.0, depth), instance)
    with pytest.raises(ValidationError, match="depth: .*non-finite"):
        view(np.where(instance > 0, -np.nan, depth), instance)
    # the bounds its validation found, kept for the writer: the image's least and largest
    for image in (depth, sky, signed, np.where(instance > 0, 6.6, sky)):
        bounds = view(image, instance).depth_bounds
        assert bounds == (float(image.min()), float(image.max()))
        assert np.signbit(bounds[0]) == np.signbit(image.min())
    for name, matrix in (("intrinsics", k), ("T_world_camera", np.eye(4))):
        broken = matrix.copy()
        broken[0, 1] = np.nan
        with pytest.raises(ValidationError, match=f"{name}: contains non-finite values"):
            ViewRecord(**{**view(depth, instance).__dict__, name: broken})


def test_a_view_record_refuses_a_row_outside_its_image_or_off_its_object():
    import numpy as np

    from gpnet_datagen.schemas.views import LabelRows, ViewRecord

    def row(u: int, v: int, instance: int = 1) -> LabelRows:
        return LabelRows(
            uv=np.array([[u, v]], np.int32),
            q=np.array([0], np.uint8),
            epsilon=np.array([0.5], np.float32),
            collision_free=np.array([False]),
            quaternion=np.array([[1.0, 0, 0, 0]], np.float32),
            width=np.array([0.05], np.float32),
            contact_depth=np.array([0.5], np.float32),
            grasp_id=np.array([0], np.int32),
            object_index=np.array([instance], np.int32),
            tcp_uv=np.array([[3.0, 2.0]], np.float32),
            tcp_depth=np.array([0.5], np.float32),
        )

    instance = np.zeros((6, 8), np.uint16)
    instance[2:4, 3:5] = 1
    fields = dict(
        group_id="x",
        pose_index=0,
        view_index=0,
        depth=np.full((6, 8), 0.5, np.float32),
        instance=instance,
        intrinsics=np.array([[500.0, 0.0, 3.5], [0.0, 500.0, 2.5], [0.0, 0.0, 1.0]]),
        T_world_camera=np.eye(4),
    )
    assert len(ViewRecord(**fields, labels=row(3, 2)).labels) == 1
    for u, v in ((-1, 2), (3, -1), (8, 2), (3, 6), (-(2**31), 0)):
        with pytest.raises(ValidationError, match="labels.uv: pixel outside the image"):
            ViewRecord(**fields, labels=row(u, v))
    with pytest.raises(ValidationError, match="does not show the row's object"):
        ViewRecord(**fields, labels=row(0, 0))


def test_run_options_keep_the_configs_storage_settings(tmp_path):
    """--scenes, --scene-mode and --support rebuild the run config; the storage settings of
    ``--config`` (left out of its dumps, as they are not part of the run's identity) stay."""
    from gpnet_datagen.datagen.cli import build_parser, with_run_options
    from gpnet_datagen.datagen.presets import build_config

    path = tmp_path / "run.yaml"
    path.write_text("storage:\n  endpoint_url: http://minio:9000\n  region: eu-west-1\n")
    for options in (["--scenes", "2"], ["--scene-mode", "piled"], ["--support", "shelf"], []):
        args = build_parser().parse_args(["run", "--config", str(path), *options])
        config = with_run_options(build_config(args.preset, args.config), args)
        assert config.storage.endpoint_url == "http://minio:9000", options
        assert config.storage.region == "eu-west-1", options
    args = build_parser().parse_args(
        ["run", "--config", str(path), "--scenes", "3", "--endpoint-url", "http://s3:9000"]
    )
    config = with_run_options(build_config(args.preset, args.config), args)
    assert config.scenes.count == 3 and config.storage.endpoint_url == "http://s3:9000"
    assert config.storage.region == "eu-west-1"
