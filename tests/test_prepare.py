"""Mesh preparation (SPEC §1) on shapes made here and on the embedded catalogue."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from conftest import catalogue_urdf
from gpnet_datagen.schemas import MeshConfig, MeshError
from gpnet_datagen.workers.mesh.mesh_io import load_source
from gpnet_datagen.workers.mesh.prepare import prepare_mesh

REJECTS = json.loads((Path(__file__).parent / "data" / "random_urdfs_rejects.json").read_text())


def prepare(source, seed=0, config=MeshConfig()):
    return prepare_mesh(load_source(source, "t"), config, np.random.default_rng(seed))


def check_body(prepared, config=MeshConfig()):
    mesh = prepared.mesh
    assert mesh.is_watertight and mesh.body_count == 1 and mesh.volume > 0
    extents = mesh.bounding_box_oriented.primitive.extents
    if prepared.size_cap < 1.0:  # a long object: its largest extent capped (SPEC §1)
        assert prepared.extent == pytest.approx(config.max_extent, rel=1e-9)
        assert prepared.width < config.width_max
    else:
        assert config.width_min <= prepared.width <= config.width_max
        assert prepared.extent <= config.max_extent
    assert np.min(extents) == pytest.approx(prepared.width, rel=1e-3)
    assert np.max(extents) == pytest.approx(prepared.extent, rel=1e-3)
    np.testing.assert_allclose(mesh.center_mass, 0.0, atol=1e-9)


def test_convex_decomposition_is_fused_into_one_body():
    prepared = prepare(catalogue_urdf(0))
    assert prepared.source_pieces == 5
    check_body(prepared)
    # the fused body keeps the pieces' volume: a union of overlapping-by-dilation pieces
    raw = load_source(catalogue_urdf(0), "t")
    pieces = trimesh.Trimesh(raw.vertices, raw.faces).split(only_watertight=False)
    source_volume = sum(abs(p.volume) for p in pieces) * prepared.scale**3
    assert prepared.mesh.volume == pytest.approx(source_volume, rel=0.02)


def test_urdf_scale_is_applied_and_recorded(tmp_path):
    trimesh.creation.box((2.0, 3.0, 4.0)).export(tmp_path / "box.stl")
    (tmp_path / "box.urdf").write_text(
        '<robot name="b"><link name="l"><collision><geometry>'
        '<mesh filename="box.stl" scale="0.5 0.5 0.5"/></geometry></collision></link></robot>'
    )
    raw = load_source(tmp_path / "box.urdf", "b")
    np.testing.assert_allclose(raw.source_scale, 0.5)
    np.testing.assert_allclose(np.ptp(raw.vertices, axis=0), [1.0, 1.5, 2.0])
    prepared = prepare(tmp_path / "box.urdf")
    assert prepared.scale == pytest.approx(prepared.width / 1.0)


@pytest.mark.parametrize("suffix", [".obj", ".stl", ".ply", ".off", ".glb"])
def test_formats_prepare(tmp_path, suffix):
    path = tmp_path / f"shape{suffix}"
    trimesh.creation.capsule(height=0.05, radius=0.02).export(path)
    check_body(prepare(path))


def test_textured_obj_loses_its_seams(tmp_path):
    # every face carries its own texture coordinates, so a loader splits every vertex
    box = trimesh.creation.box((1.0, 1.0, 2.0))
    lines = [f"v {x} {y} {z}" for x, y, z in box.vertices]
    lines += [f"vt {u} {v}" for u, v in np.random.default_rng(0).uniform(size=(3 * 12, 2))]
    for i, (a, b, c) in enumerate(box.faces + 1):
        lines.append(f"f {a}/{3 * i + 1} {b}/{3 * i + 2} {c}/{3 * i + 3}")
    path = tmp_path / "textured.obj"
    path.write_text("\n".join(lines) + "\n")
    split = trimesh.load(path, process=False)
    assert len(split.vertices) > 8  # the seams are there before preparation
    prepared = prepare(path)
    check_body(prepared)
    assert len(prepared.mesh.vertices) == 8


def test_large_source_is_rescaled_and_its_factor_recorded():
    prepared = prepare(trimesh.creation.box((10.0, 12.0, 14.0)))
    check_body(prepared)
    assert prepared.scale == pytest.approx(prepared.width / 10.0)


def test_nan_vertex_mesh_is_rejected():
    with pytest.raises(MeshError) as info:
        prepare(catalogue_urdf(168))
    assert info.value.reason == "non_finite_vertices"
    assert "NaN" in str(info.value)


@pytest.mark.parametrize(
    ("make", "reason"),
    [
        (lambda p: p.with_suffix(".obj").write_bytes(b""), "no_faces"),
        (lambda p: p.with_suffix(".obj").write_bytes(bytes(range(256)) * 8), "no_faces"),
        (
            lambda p: p.with_suffix(".obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"),
            "non_positive_volume",
        ),
        (lambda p: p.with_suffix(".xyz").write_text("1 2 3\n"), "unsupported_format"),
    ],
    ids=["empty", "random-bytes", "single-triangle", "unsupported"],
)
def test_bad_files_raise_a_typed_error(tmp_path, make, reason):
    make(tmp_path / "bad")
    path = next(tmp_path.iterdir())
    with pytest.raises(MeshError) as info:
        prepare(path)
    assert info.value.reason == reason
    assert isinstance(info.value, ValueError)


def test_missing_file_and_missing_urdf_mesh(tmp_path):
    with pytest.raises(MeshError) as info:
        prepare(tmp_path / "nothing.obj")
    assert info.value.reason == "missing_file"
    (tmp_path / "r.urdf").write_text(
        '<robot name="r"><link name="l"><visual><geometry><mesh filename="gone.obj"/>'
        "</geometry></visual></link></robot>"
    )
    with pytest.raises(MeshError, match="missing mesh") as info:
        prepare(tmp_path / "r.urdf")
    assert info.value.reason == "missing_file"


def test_open_surface_is_rejected():
    sphere = trimesh.creation.icosphere(2)
    keep = sphere.triangles_center[:, 2] < 0.3  # a bowl: a large hole at the top
    open_mesh = trimesh.Trimesh(sphere.vertices, sphere.faces[keep])
    with pytest.raises(MeshError) as info:
        prepare(open_mesh)
    assert info.value.reason in ("not_watertight", "non_positive_volume")


def test_micrometre_object_is_outside_the_scale_bounds():
    with pytest.raises(MeshError, match="factor") as info:
        prepare(trimesh.creation.box((1e-5, 1.2e-5, 1.4e-5)))
    assert info.value.reason == "scale_out_of_range"


def test_too_many_faces_is_refused():
    with pytest.raises(MeshError) as info:
        prepare(trimesh.creation.icosphere(3), config=MeshConfig(max_faces=100))
    assert info.value.reason == "too_many_faces"


def test_rescale_width_is_drawn_from_the_seed():
    a, b, c = (prepare(trimesh.creation.box((1, 2, 3)), seed=s).width for s in (1, 1, 2))
    assert a == b != c


def test_known_disconnected_objects_are_rejected_as_several_bodies():
    # 217's pieces stand apart by 6.6% of its smallest extent: two bodies, not one
    with pytest.raises(MeshError) as info:
        prepare(catalogue_urdf(217))
    assert info.value.reason == "multiple_bodies"


@pytest.mark.slow
def test_catalogue_sample_prepares_into_single_watertight_bodies():
    sample = np.random.default_rng(7).choice(1000, 150, replace=False)
    for index in sorted(int(i) for i in sample):
        key = f"{index:03d}"
        if key in REJECTS:
            with pytest.raises(MeshError) as info:
                prepare(catalogue_urdf(index))
            assert info.value.reason == REJECTS[key], key
        else:
            check_body(prepare(catalogue_urdf(index)))


def test_urdf_with_several_meshes_is_refused_not_half_read(tmp_path):
    trimesh.creation.box((1.0, 1.0, 1.0)).export(tmp_path / "a.stl")
    part = '<collision><geometry><mesh filename="a.stl"/></geometry></collision>'
    (tmp_path / "two.urdf").write_text(
        f'<robot name="t"><link name="l">{part}{part}</link></robot>'
    )
    with pytest.raises(MeshError, match="2 meshes") as info:
        prepare(tmp_path / "two.urdf")
    assert info.value.reason == "unsupported_format"


def open_tube(inner: float = 0.3, outer: float = 0.5, height: float = 1.0) -> trimesh.Trimesh:
    """A thick-walled tube open at both ends (a handle modelled on its own): not convex."""
    ring = trimesh.creation.annulus(r_min=inner, r_max=outer, height=height, sections=24)
    caps = np.abs(ring.face_normals[:, 2]) > 0.9
    return trimesh.Trimesh(ring.vertices, ring.faces[~caps])


def test_a_piece_is_convex_up_to_the_tolerance_with_or_without_holes():
    from gpnet_datagen.workers.mesh.fuse import nearly_convex

    tol = MeshConfig().convex_piece_tolerance
    box = trimesh.creation.box((1, 1, 1))
    assert nearly_convex(box, tol)
    # a decomposition's piece a hair off its hull: exact convexity says no, the tolerance yes
    dented = box.subdivide()
    centre = np.argmin(np.linalg.norm(dented.vertices - [0.5, 0, 0], axis=1))
    dented.vertices[centre] -= [1e-3, 0, 0]
    assert not dented.is_convex and nearly_convex(dented, tol)
    assert not nearly_convex(dented, 1e-5)
    ell = trimesh.boolean.union(
        [
            trimesh.creation.box((2, 1, 1)),
            trimesh.creation.box((1, 1, 2)).apply_translation([-0.5, 0, 1]),
        ],
        engine="manifold",
    )
    assert ell.is_watertight and not nearly_convex(ell, tol)
    # with holes: a box missing a face is its hull's piece; an open tube is not
    holed = trimesh.Trimesh(box.vertices, box.faces[2:])
    assert not holed.is_watertight and nearly_convex(holed, tol)
    assert not nearly_convex(open_tube(), tol)


def test_an_open_piece_that_is_not_convex_is_refused_not_filled_in():
    """SPEC §1: a piece left open after repair is refused unless it is a convex piece with a
    hole (its hull is what it meant). pybullet_data's mug models its handle as an open tube,
    which its hull would fill in (the loop closed)."""
    import pybullet_data

    with pytest.raises(MeshError) as refused:
        prepare(Path(pybullet_data.getDataPath()) / "objects" / "mug.obj")
    assert refused.value.reason == "not_watertight" and "not convex" in str(refused.value)
    # a convex piece with a hole beside another piece is still closed by its hull
    cup = trimesh.creation.box((1.0, 1.0, 1.0))
    lid = trimesh.creation.box((1.0, 1.0, 0.2))
    lid = trimesh.Trimesh(lid.vertices + [0, 0, 0.6], lid.faces[2:])
    assert not lid.is_watertight
    check_body(prepare(trimesh.util.concatenate([cup, lid])))


def test_a_scan_like_teddy_whose_union_leaves_an_empty_body_does_not_crash_the_worker(tmp_path):
    """A dense, dimpled copy of the teddy's convex hulls fused into a body of no triangles
    besides the teddy: python-fcl's distance to that empty model crashed the process
    (segmentation fault). The empty body is dropped and the teddy prepares."""
    from gpnet_datagen.datagen.bench.bench_scans import scan_meshes

    teddy = next(p for p in scan_meshes(tmp_path, 6) if p.stem == "scan-teddy")
    prepared = prepare(teddy)
    assert prepared.mesh.is_watertight and prepared.mesh.volume > 0
