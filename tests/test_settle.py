"""SPEC §2a's settle on the convex hull, and SPEC §1's sizes, on shapes made here: thin bars,
plates, cups and scan-like meshes, with the answers physics gives them."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from gpnet_datagen.schemas import MeshConfig, MeshError
from gpnet_datagen.schemas.config import AnnotationConfig
from gpnet_datagen.workers.annotate import holding_poses
from gpnet_datagen.workers.mesh.mesh_io import load_source
from gpnet_datagen.workers.mesh.prepare import prepare_mesh
from gpnet_datagen.workers.mesh.stable_poses import stable_poses
from gpnet_datagen.workers.physics.settle import RigidHull, settle_motion

REAL_SIZE = AnnotationConfig.model_validate({"mesh": {"rescale": "none"}})


def plate(radius=0.11, thickness=0.008, foot=(0.06, 0.07), foot_height=0.006) -> trimesh.Trimesh:
    """A flat disc on a foot ring (a plate), its top at z = 0."""
    disc = trimesh.creation.cylinder(radius, thickness, sections=96)
    disc.apply_translation((0, 0, -thickness / 2))
    ring = trimesh.creation.annulus(foot[0], foot[1], foot_height + 1e-3, sections=96)
    ring.apply_translation((0, 0, -thickness - foot_height / 2 + 5e-4))
    return trimesh.boolean.union([disc, ring], engine="manifold")


def cup(size=(0.08, 0.07, 0.09), wall=0.006) -> trimesh.Trimesh:
    """A box with an open cavity from the top."""
    inner = trimesh.creation.box((size[0] - 2 * wall, size[1] - 2 * wall, size[2]))
    inner.apply_translation((0, 0, wall))
    return trimesh.boolean.difference([trimesh.creation.box(size), inner], engine="manifold")


def poses_that_hold(mesh: trimesh.Trimesh, config=REAL_SIZE, oid="t"):
    """The prepared object, its quasi-static poses and their settle, as annotate makes them."""
    raw = load_source(mesh, oid)
    prepared = prepare_mesh(raw, config.mesh, np.random.default_rng(0))
    T, p = stable_poses(prepared.mesh, config.stable_poses, config.table.top_z, oid)
    return prepared, *holding_poses(prepared.mesh, T, p, config, oid)


def down_axis(T_world_object: np.ndarray) -> np.ndarray:
    """(P, 3) the object-frame direction that points down in each pose."""
    return -T_world_object[:, 2, :3]


def test_a_thin_bar_keeps_both_flat_poses_within_half_a_millimetre():
    bar = trimesh.creation.box((0.200, 0.020, 0.002))
    prepared, T, _, settle = poses_that_hold(bar)
    assert prepared.scale == 1.0 and prepared.size_cap == 1.0  # rescale none keeps its size
    flat = np.abs(down_axis(T) @ prepared_axis(prepared, 2)) > 0.999
    assert flat.sum() == 2, settle  # face down and face up, both kept
    for index in np.flatnonzero(settle.kept)[flat]:
        assert settle.moved[index] < 5e-4 and settle.turned[index] < 0.5


def prepared_axis(prepared, k: int) -> np.ndarray:
    """The prepared mesh's k-th principal box axis (smallest extent last for k = 2)."""
    box = prepared.mesh.bounding_box_oriented
    axes = box.primitive.transform[:3, :3]
    order = np.argsort(box.primitive.extents)[::-1]
    return axes[:, order[k]]


def test_a_plate_keeps_face_up_on_its_foot_and_face_down_on_its_top():
    prepared, T, _, settle = poses_that_hold(plate())
    downs = down_axis(T)
    assert np.any(downs[:, 2] < -0.999), downs  # face up: resting on the foot ring
    assert np.any(downs[:, 2] > 0.999), downs  # face down: resting on the top
    flat = np.abs(downs[:, 2]) > 0.999
    kept = np.flatnonzero(settle.kept)[flat]
    assert np.all(settle.moved[kept] < 5e-4) and np.all(settle.turned[kept] < 0.5)


def test_a_cup_and_a_solid_box_of_its_hull_keep_the_same_poses():
    hollow, T_cup, _, cup_settle = poses_that_hold(cup())
    full, T_box, _, box_settle = poses_that_hold(trimesh.creation.box((0.08, 0.07, 0.09)))
    # the cup's centre of mass lies lower than the box's: compare the faces they rest on
    assert hollow.mesh.volume < 0.5 * full.mesh.volume
    cup_faces = {tuple(np.round(d, 3)) for d in down_axis(T_cup)}
    box_faces = {tuple(np.round(d, 3)) for d in down_axis(T_box)}
    assert cup_faces == box_faces and len(cup_faces) == 6
    assert cup_settle.kept.all() and box_settle.kept.all()


def scan_like(mesh: trimesh.Trimesh, faces: int, noise: float, seed: int) -> trimesh.Trimesh:
    """``mesh`` subdivided to at least ``faces`` triangles, each vertex moved along its
    normal by seeded noise of ``noise`` metres (a scan's surface)."""
    vertices, triangles = mesh.vertices, mesh.faces
    while len(triangles) < faces:
        vertices, triangles = trimesh.remesh.subdivide(vertices, triangles)
    dense = trimesh.Trimesh(vertices, triangles)
    rng = np.random.default_rng(seed)
    moved = dense.vertices + dense.vertex_normals * rng.normal(0, noise, (len(dense.vertices), 1))
    return trimesh.Trimesh(moved, dense.faces)


@pytest.mark.parametrize("name", ["fork", "plate", "cup", "knife"])
def test_thin_flat_and_concave_scans_keep_a_pose_at_a_size_that_fits_the_views(name):
    shapes = {
        "fork": lambda: trimesh.creation.box((0.18, 0.025, 0.003)),
        "plate": plate,
        "cup": cup,
        "knife": lambda: trimesh.creation.box((0.21, 0.02, 0.0015)),
    }
    mesh = scan_like(shapes[name](), 16_000, 1e-4, seed=len(name))
    assert len(mesh.faces) >= 12_000
    config = AnnotationConfig()  # the default: SPEC §1's width, then the cap
    prepared, T, _, settle = poses_that_hold(mesh, config, name)
    assert settle.kept.any()
    assert prepared.extent <= config.mesh.max_extent * (1 + 1e-9)
    assert settle.kept.sum() >= 2, settle


def test_a_long_bar_is_capped_at_max_extent_and_keeps_its_size_without_rescale():
    bar = trimesh.creation.box((0.200, 0.020, 0.002))
    config = MeshConfig()
    drawn = np.random.default_rng(0).uniform(config.width_min, config.width_max)
    capped = prepare_mesh(load_source(bar, "bar"), config, np.random.default_rng(0))
    extents = np.sort(capped.mesh.bounding_box_oriented.primitive.extents)
    assert extents[-1] == pytest.approx(0.30, rel=1e-6)  # not 6-10 m
    assert capped.size_cap == pytest.approx(0.30 / (0.200 * drawn / 0.002), rel=1e-9)
    assert capped.width == pytest.approx(drawn * capped.size_cap, rel=1e-12)
    kept = prepare_mesh(
        load_source(bar, "bar"), MeshConfig(rescale="none"), np.random.default_rng(0)
    )
    assert kept.scale == 1.0 and kept.size_cap == 1.0
    assert np.allclose(np.sort(kept.mesh.extents), [0.002, 0.020, 0.200])
    # a compact object keeps SPEC §1's draw exactly: no cap, the drawn width
    cube = prepare_mesh(
        load_source(trimesh.creation.box((1.0, 1.2, 1.4)), "cube"),
        config,
        np.random.default_rng(0),
    )
    assert cube.size_cap == 1.0 and cube.width == drawn and cube.scale == drawn / 1.0


def test_no_pose_holds_names_the_least_motion_and_the_shape_settled():
    from gpnet_datagen.schemas.config import StablePoseConfig

    strict = REAL_SIZE.model_copy(
        update={"stable_poses": StablePoseConfig(max_translation=1e-9, max_rotation_deg=1e-9)}
    )
    with pytest.raises(MeshError) as refused:
        poses_that_hold(trimesh.creation.box((0.05, 0.06, 0.07)), strict)
    assert refused.value.reason == "no_pose_holds"
    assert "convex hull" in refused.value.message and "least motion" in refused.value.message


def leaning_block(shift: float, side: float = 0.04, height: float = 0.06) -> trimesh.Trimesh:
    """A parallelepiped on a ``side`` square base whose top is shifted by ``shift`` along x:
    its centre of mass lies ``shift / 2`` along x from the base's centre."""
    base = [(0, 0, 0), (side, 0, 0), (side, side, 0), (0, side, 0)]
    points = base + [(x + shift, y, height) for x, y, _ in base]
    return trimesh.convex.convex_hull(np.array(points, dtype=float))


@pytest.mark.parametrize(("shift", "holds"), [(0.02, True), (0.06, False)])
def test_a_body_tips_from_a_face_its_centre_of_mass_is_past(shift, holds):
    """On its base, a block whose centre of mass lies over the base stays; one whose centre
    of mass lies 1 cm past the base's edge (shift / 2 = 3 cm on a 4 cm base) tips over."""
    block = leaning_block(shift)
    mesh = trimesh.Trimesh(block.vertices - block.center_mass, block.faces)
    T = np.eye(4)
    T[2, 3] = -mesh.vertices[:, 2].min()  # the base on the table
    moved, turned = settle_motion(RigidHull.of(mesh), T[None], 0.0, REAL_SIZE.stable_poses)
    assert bool(moved[0] <= 0.002 and turned[0] <= 2.0) == holds, (moved, turned)
    if not holds:
        assert turned[0] > 20.0  # it falls onto its side, not a wobble


def test_the_settled_body_carries_the_solids_mass_properties_not_its_hulls():
    """A 4 x 6 x 10 cm box: principal moments m (b² + c²) / 12 at the settle's mass, axes a
    proper rotation, the hull's vertices in that frame; a cup of the same hull has the cup's
    own, smaller moments (pybullet would derive the hull's)."""
    from gpnet_datagen.workers.physics.settle import _MASS

    a, b, c = 0.04, 0.06, 0.10
    box = RigidHull.of(trimesh.creation.box((a, b, c)))
    expected = _MASS / 12 * np.array([b * b + c * c, a * a + c * c, a * a + b * b])
    assert np.allclose(np.sort(box.inertia), np.sort(expected), rtol=1e-9)
    R = box.R_object_principal
    assert np.allclose(R.T @ R, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    hull = trimesh.creation.box((a, b, c)).convex_hull.vertices
    assert np.allclose(np.sort(np.abs(box.vertices), axis=0), np.sort(np.abs(hull @ R), axis=0))
    hollow = cup((a, b, c), wall=0.004)
    centred = trimesh.Trimesh(hollow.vertices - hollow.center_mass, hollow.faces)
    own, of_hull = RigidHull.of(centred), RigidHull.of(centred.convex_hull)
    assert not np.allclose(np.sort(own.inertia), np.sort(of_hull.inertia), rtol=0.02)
