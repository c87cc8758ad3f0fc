"""Exact collision bodies, poses that hold, shells that are one object (SPEC §2a)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from conftest import catalogue_urdf
from gpnet_datagen.schemas import AnnotationConfig, MeshError
from gpnet_datagen.schemas.config import CollisionConfig, StablePoseConfig
from gpnet_datagen.workers import annotate_object
from gpnet_datagen.workers.grasps.collision import collision_bodies, outward_error
from gpnet_datagen.workers.physics.settle import RigidHull, settle_motion

FEW = AnnotationConfig(sampling={"target_grasps": 10})


def ell() -> trimesh.Trimesh:
    long = trimesh.creation.box((0.08, 0.02, 0.02))
    foot = trimesh.creation.box((0.02, 0.02, 0.06))
    foot.apply_translation([-0.03, 0.0, 0.04])
    return long.union(foot)


def cup() -> trimesh.Trimesh:
    """A 4 cm radius, 10 cm tall cup with a 5 mm wall and a 5 mm bottom."""
    outer = trimesh.creation.cylinder(radius=0.04, height=0.10, sections=64)
    inner = trimesh.creation.cylinder(radius=0.035, height=0.10, sections=64)
    inner.apply_translation([0, 0, 0.005 + 1e-4])
    return outer.difference(inner)


def test_a_catalogue_decomposition_uses_its_own_pieces():
    record = annotate_object(catalogue_urdf(1), FEW, 0)
    assert record.collision.method == "source_pieces"
    assert len(record.collision.pieces()) == record.source_pieces
    assert record.collision.outward_error <= 1e-5  # inside the fused (dilated) body


def test_an_ell_decomposes_within_the_bound_and_keeps_its_volume():
    mesh = ell()
    bodies = collision_bodies(mesh, None, CollisionConfig())
    assert bodies.method == "coacd" and len(bodies.pieces) >= 2
    assert bodies.outward_error <= CollisionConfig().max_outward_error
    # never shrunk (SPEC §11): the pieces hold the whole L, overlaps aside
    assert bodies.volume_ratio >= 0.98
    # the measure is independent of the decomposition: the hull is far outside the L
    hull = [np.asarray(mesh.convex_hull.vertices)]
    assert outward_error(mesh, hull, 2000, np.random.default_rng(1)) > 5e-3


def test_a_cup_decomposes_within_the_bound_keeps_its_volume_and_stays_open():
    mesh = cup()
    bodies = collision_bodies(mesh, None, CollisionConfig())
    assert bodies.method == "coacd"
    assert bodies.outward_error <= CollisionConfig().max_outward_error
    assert bodies.volume_ratio >= 0.95  # SPEC §11: no piece pulled in or dropped
    # a finger (1 x 2 x 5 cm) lowered into the cup meets none of the pieces
    finger = trimesh.creation.box((0.01, 0.02, 0.05))
    finger.apply_translation([0.0, 0.0, 0.03])
    manager = trimesh.collision.CollisionManager()
    for k, piece in enumerate(bodies.pieces):
        manager.add_object(str(k), trimesh.convex.convex_hull(piece))
    assert not manager.in_collision_single(finger)


def test_a_decomposition_past_the_bound_fails_naming_its_error():
    """Past the bound after the finer pass the object fails (SPEC §11): its pieces are never
    pulled in or dropped to meet it."""
    strict = CollisionConfig(max_outward_error=1e-7, coacd_thresholds=(0.3, 0.2))
    with pytest.raises(MeshError) as refused:
        collision_bodies(ell(), None, strict, "ell")
    assert refused.value.reason == "collision_body_inexact"
    assert "mm outside the surface" in refused.value.message
    assert "after 2 pass(es)" in refused.value.message
    assert refused.value.object_id == "ell"


def oblique_prism(margin: float) -> trimesh.Trimesh:
    """A 6 cm square prism 10 cm tall, leaning so that its centre of mass lies ``margin``
    inside the edge of its base."""
    a, h = 0.06, 0.10
    s = a - 2 * margin
    corners = [(0, 0, 0), (a, 0, 0), (a, a, 0), (0, a, 0)]
    corners += [(x + s, y, h) for x, y, _ in corners]
    return trimesh.convex.convex_hull(np.array(corners, dtype=float))


def test_a_pose_that_physics_topples_is_dropped_and_a_cubes_six_hold():
    cube = annotate_object(trimesh.creation.box((0.08, 0.08, 0.08)), FEW, 0)
    assert len(cube.stable_poses) == 6 and cube.dropped_poses == 0
    steady = annotate_object(oblique_prism(0.01), FEW, 0)
    tipping = annotate_object(oblique_prism(0.0002), FEW, 0)
    # the quasi-static list keeps the base (and its opposite face) for both prisms...
    assert len(steady.stable_poses) == 6 and steady.dropped_poses == 0
    # ...but with its centre of mass 0.2 mm inside the edge, physics tips it over
    assert tipping.dropped_poses == 2 and len(tipping.stable_poses) == 4
    assert tipping.settle.kept.tolist().count(False) == 2
    assert np.all(tipping.settle.moved[~tipping.settle.kept] > 0.002)
    mesh = trimesh.Trimesh(tipping.vertices, tipping.faces, process=False)
    moved, turned = settle_motion(
        RigidHull.of(mesh), tipping.stable_poses.transforms, 0.0, StablePoseConfig()
    )
    assert np.all(moved <= 0.002) and np.all(turned <= 2.0)  # the kept ones hold


def test_shells_half_a_percent_apart_are_one_object_twenty_percent_apart_are_not():
    def two_cubes(gap: float) -> trimesh.Trimesh:
        a, b = trimesh.creation.box((1, 1, 1)), trimesh.creation.box((1, 1, 1))
        b.apply_translation([1 + gap, 0, 0])
        return trimesh.util.concatenate([a, b])

    record = annotate_object(two_cubes(0.005), FEW, 0)
    assert record.source_pieces == 2
    with pytest.raises(MeshError) as refused:
        annotate_object(two_cubes(0.2), FEW, 0)
    assert refused.value.reason == "multiple_bodies"


def test_a_flat_piece_is_no_piece():
    """CoACD returned a flat piece for a scan-like mesh: its hull had no volume, and sampling
    inside it (the outward error) failed on NaN weights. Pieces must span a volume."""
    from gpnet_datagen.workers.grasps.collision import spans_volume

    square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=np.float64) * 0.01
    assert not spans_volume(square) and not spans_volume(square[:3])
    assert not spans_volume(np.vstack([square, square.mean(axis=0) + [0, 0, 1e-14]]))
    assert spans_volume(np.vstack([square, [[0.005, 0.005, 0.002]]]))
