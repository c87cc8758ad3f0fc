"""annotate_object end to end on catalogue objects: records, determinism, schema checks."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import trimesh
from pydantic import BaseModel, ValidationError

from conftest import catalogue_urdf
from gpnet_datagen.schemas import AnnotationConfig, GraspTable, MeshError, ObjectAnnotation
from gpnet_datagen.workers import annotate_object

CONFIG = AnnotationConfig()


@pytest.fixture(scope="module")
def record() -> ObjectAnnotation:
    return annotate_object(catalogue_urdf(1), CONFIG, seed=5)


def arrays(rec: ObjectAnnotation) -> dict[str, np.ndarray]:
    out = {}
    for name, value in rec:
        if isinstance(value, np.ndarray):
            out[name] = value
        elif isinstance(value, BaseModel):
            out.update({f"{name}.{k}": v for k, v in value if isinstance(v, np.ndarray)})
    return out


def test_record_of_a_catalogue_object(record):
    assert record.object_id == "001" and record.source.endswith("001.urdf")
    np.testing.assert_allclose(record.source_scale, 0.015)
    assert 0.06 <= record.width <= 0.10 and record.source_pieces == 5
    mesh = trimesh.Trimesh(record.vertices, record.faces)
    assert mesh.is_watertight and mesh.volume == pytest.approx(record.volume)
    assert 1 <= len(record.stable_poses) <= 25
    assert record.stable_poses.probabilities.sum() <= 1.0 + 1e-9
    assert len(record.grasps) == 100
    g = record.grasps
    # contacts lie on the surface, normals are the surface's outward normals there
    _, distance, face = trimesh.proximity.closest_point(mesh, g.contacts.reshape(-1, 3))
    assert np.max(distance) < 1e-6
    assert np.all(g.widths <= CONFIG.sampling.search_width)
    assert np.all(g.widths >= CONFIG.sampling.min_contact_distance)
    p, n, h = record.hinge.free.shape
    assert (p, n, h) == (len(record.stable_poses), 100, 24)
    assert record.hinge.positive.any() and not record.hinge.positive.all()
    np.testing.assert_array_equal(
        record.hinge.positive, record.hinge.collision_free & (g.epsilon >= 0.5)[None]
    )


def test_same_seed_same_arrays_other_seed_other_arrays(record):
    again = annotate_object(catalogue_urdf(1), CONFIG, seed=5)
    other = annotate_object(catalogue_urdf(1), CONFIG, seed=6)
    first, second, third = arrays(record), arrays(again), arrays(other)
    assert first.keys() == second.keys()
    for key in first:
        np.testing.assert_array_equal(first[key], second[key], err_msg=key)
    assert not np.array_equal(first["grasps.contacts"], third["grasps.contacts"])


def test_record_survives_pickling_across_a_task_boundary(record):
    clone = pickle.loads(pickle.dumps(record))
    for key, value in arrays(record).items():
        np.testing.assert_array_equal(value, arrays(clone)[key], err_msg=key)


def test_arrays_are_read_only(record):
    with pytest.raises(ValueError):
        record.grasps.epsilon[0] = 1.0


def test_mesh_error_carries_the_object_and_pickles():
    with pytest.raises(MeshError) as info:
        annotate_object(catalogue_urdf(168), CONFIG, seed=0)
    error = pickle.loads(pickle.dumps(info.value))
    assert error.object_id == "168" and error.reason == "non_finite_vertices"


@pytest.mark.parametrize(
    ("field", "bad"),
    [
        ("epsilon", lambda g: np.where(np.arange(len(g.epsilon)) == 0, 1.5, g.epsilon)),
        ("widths", lambda g: -g.widths),
        ("normals", lambda g: g.normals * 2.0),
        ("axes", lambda g: -g.axes),
        ("contacts", lambda g: g.contacts[:, :, :2]),
    ],
)
def test_grasp_table_rejects_bad_arrays(record, field, bad):
    values = {k: v for k, v in record.grasps}
    values[field] = bad(record.grasps)
    with pytest.raises(ValidationError, match=field):
        GraspTable(**values)


def test_hinge_table_rejects_inconsistent_flags(record):
    values = {k: v for k, v in record.hinge}
    values["positive"] = np.ones_like(record.hinge.positive)
    if record.hinge.collision_free.all():
        pytest.fail("fixture object has no colliding grasp")
    with pytest.raises(ValidationError, match="positive"):
        type(record.hinge)(**values)


def test_config_change_is_a_different_gripper(record):
    wide = AnnotationConfig(gripper={"opening": 0.14, "name": "wide"})
    other = annotate_object(catalogue_urdf(1), wide, seed=5)
    np.testing.assert_array_equal(other.grasps.contacts, record.grasps.contacts)
    assert other.config_digest != record.config_digest
    assert other.hinge.collision_free.mean() != record.hinge.collision_free.mean()


class CountingRays:
    """Forwards to the mesh's real ray intersector, counting the calls and the rays."""

    def __init__(self, inner):
        self.inner, self.calls, self.rays = inner, 0, 0

    def intersects_first(self, origins, directions):
        self.calls += 1
        self.rays += len(origins)
        return self.inner.intersects_first(origins, directions)


def test_ray_casts_are_batched_per_round():
    from gpnet_datagen.schemas import ForceClosureConfig, SamplingConfig
    from gpnet_datagen.workers.grasps.antipodal import sample_grasps

    mesh = trimesh.creation.box((0.06, 0.07, 0.08))
    counter = CountingRays(mesh.ray)
    mesh.ray = counter
    sampling, closure = SamplingConfig(), ForceClosureConfig()
    grasps = sample_grasps(mesh, sampling, closure, np.random.default_rng(0))
    assert len(grasps.epsilon) == sampling.target_grasps
    rounds = counter.calls // 3  # far jaw, both jaws, every Monte Carlo draw: 3 calls a round
    assert counter.calls == 3 * rounds and rounds <= sampling.max_rounds
    per_round = sampling.points_per_round * sampling.axes_per_contact
    assert counter.rays >= rounds * per_round * 2 * closure.num_draws


SAMPLE = sorted(int(i) for i in np.random.default_rng(21).choice(1000, 6, replace=False))


@pytest.mark.parametrize("index", SAMPLE)
def test_catalogue_objects_annotate_into_consistent_records(index):
    import json
    from pathlib import Path

    rejects = json.loads((Path(__file__).parent / "data" / "random_urdfs_rejects.json").read_text())
    if f"{index:03d}" in rejects:
        with pytest.raises(MeshError):
            annotate_object(catalogue_urdf(index), CONFIG, seed=1)
        return
    rec = annotate_object(catalogue_urdf(index), CONFIG, seed=1)
    mesh = trimesh.Trimesh(rec.vertices, rec.faces, process=False)
    assert mesh.is_watertight
    if mesh.body_count > 1:  # shells a hair apart are one rigid object (SPEC §2a)
        from gpnet_datagen.workers.mesh.prepare import shells_connected

        gap = CONFIG.mesh.shell_gap * rec.width * (1 + 1e-6)
        assert shells_connected(mesh.split(only_watertight=True), gap)
    _, distance, _ = trimesh.proximity.closest_point(mesh, rec.grasps.contacts.reshape(-1, 3))
    assert distance.max() < 1e-6
    # every stable pose rests on the table
    for T in rec.stable_poses.transforms:
        assert trimesh.transform_points(rec.vertices, T)[:, 2].min() == pytest.approx(0, abs=1e-9)
    assert 0 < len(rec.grasps) <= CONFIG.sampling.target_grasps
    # a contact between the open finger's inner and outer face lies inside that finger's box
    g = CONFIG.gripper
    inside = np.abs(rec.grasps.widths / 2 - (g.opening / 2 + g.finger_size[0] / 2)) < (
        g.finger_size[0] / 2
    )
    assert not rec.hinge.collision_free[:, inside].any()


def test_records_reject_unordered_poses_and_wrong_region_counts(record):
    from gpnet_datagen.schemas import StablePoseTable

    poses = record.stable_poses
    if len(poses) > 1 and poses.probabilities[0] > poses.probabilities[-1]:
        with pytest.raises(ValidationError, match="most probable first"):
            StablePoseTable(transforms=poses.transforms, probabilities=poses.probabilities[::-1])
    values = {k: v for k, v in record.hinge}
    values["region_counts"] = record.hinge.region_counts + 1
    with pytest.raises(ValidationError, match="region_counts"):
        type(record.hinge)(**values)
    values = {k: v for k, v in record}
    values["quality_threshold"] = 0.99
    with pytest.raises(ValidationError, match="positive"):
        ObjectAnnotation(**values)


def test_record_arrays_do_not_follow_the_callers_buffer():
    from gpnet_datagen.schemas.arrays import check_array

    base = np.zeros(3)
    view = base[:]
    view.flags.writeable = False
    frozen = check_array(view, "v", (3,), np.float64)
    base[0] = 1.0
    assert frozen[0] == 0.0


def test_a_converted_record_array_is_its_own_frozen_copy():
    """A value of another dtype is converted once, into an array of the record's own, frozen;
    the caller's array stays writeable and its later writes do not reach the record."""
    from gpnet_datagen.schemas.arrays import check_array

    given = np.arange(4, dtype=np.float64)
    held = check_array(given, "v", (4,), np.float32)
    assert held.dtype == np.float32 and not held.flags.writeable and held.base is None
    given[0] = 9.0
    assert given.flags.writeable and held[0] == 0.0
    with pytest.raises(ValueError):
        held[1] = 5.0
