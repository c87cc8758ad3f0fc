"""What made a store: the software record of the manifest and the commits, the refusal of a
resume or a task under other versions, validate's check, and the data digest."""

from __future__ import annotations

import json
import platform
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh

from conftest import CATALOGUE, small_config, write_small_store
from gpnet_datagen.datagen.cli import main
from gpnet_datagen.datagen.task import process_object
from gpnet_datagen.storage.checks.data_digest import data_digest
from gpnet_datagen.storage.checks.validate import validate_store
from gpnet_datagen.storage.layout import commit_key
from gpnet_datagen.storage.reader import read_commits
from gpnet_datagen.storage.software import BYTE_DEPENDENCIES, software_versions
from gpnet_datagen.storage.store import get_bytes, open_store, set_bytes
from gpnet_datagen.storage.writer import StoreError, create_store, read_manifest
from gpnet_datagen.workers.mesh.canonical_order import canonical_mesh
from gpnet_datagen.workers.mesh.fuse import fuse_pieces
from gpnet_datagen.workers.mesh.mesh_io import read_bundle


@pytest.fixture(scope="module")
def small_store(tmp_path_factory) -> Path:
    """Two annotated objects of the default catalogue and one failed commit."""
    from gpnet_datagen.storage.writer import write_failure

    folder = tmp_path_factory.mktemp("software") / "run.zarr"
    store = write_small_store(str(folder), (1, 3))
    write_failure(store, "168", "object", "non_finite_vertices", "NaN vertices", source="168.urdf")
    return folder


def edited_copy(store: Path, folder: Path, edit) -> Path:
    """A copy of ``store`` in ``folder`` whose root manifest ``edit`` changed in place."""
    copy = folder / store.name
    shutil.copytree(store, copy)
    document = json.loads((copy / "zarr.json").read_text())
    edit(document["attributes"]["gpnet_datagen"])
    (copy / "zarr.json").write_text(json.dumps(document))
    return copy


def test_the_manifest_and_every_commit_record_the_software_that_made_them(small_store, capsys):
    here = software_versions()
    manifest = read_manifest(open_store(small_store, read_only=True))
    assert manifest.software == here
    assert manifest.software.python == platform.python_version()
    assert tuple(manifest.software.dependencies) == BYTE_DEPENDENCIES
    assert manifest.software.dependencies["manifold3d"].startswith("4.")
    commits = read_commits(open_store(small_store, read_only=True))
    assert {c.status for c in commits} == {"ok", "failed"}
    assert {c.software_sha256 for c in commits} == {here.digest()}
    assert main(["info", str(small_store)]) == 0
    printed = capsys.readouterr().out
    for name in ("python", "gpnet-datagen", *BYTE_DEPENDENCIES):
        line = next(line for line in printed.splitlines() if line.split()[:1] == [name])
        assert line.split()[1] == (
            here.package
            if name == "gpnet-datagen"
            else here.python
            if name == "python"
            else here.dependencies[name]
        )
    assert main(["info", str(small_store), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["software"]["numpy"] == np.__version__
    assert "data_sha256" not in info  # it reads every byte: only when asked


@pytest.mark.parametrize(
    ("edit", "named"),
    [
        (lambda m: m["software"]["dependencies"].update(manifold3d="3.5.4"), "manifold3d: 3.5.4"),
        (lambda m: m["software"]["dependencies"].update(zarr=""), "zarr: not installed"),
        (lambda m: m["software"].update(python="3.10.14"), "Python: 3.10.14"),
        (lambda m: m["software"].update(package_sha256="0" * 64), "gpnet-datagen's source"),
        (lambda m: m.update(software=None), "before stores recorded the software"),
    ],
)
def test_adding_to_a_store_under_other_software_is_refused_naming_it(
    small_store, tmp_path, edit, named
):
    copy = edited_copy(small_store, tmp_path, edit)
    with pytest.raises(StoreError, match=named.replace("(", r"\(")) as caught:
        create_store(copy, small_config(), 0)
    if "3.5.4" in named:  # both versions, the store's and this machine's
        here = software_versions().dependencies["manifold3d"]
        assert f"3.5.4 (store) vs {here} (here)" in str(caught.value)


def test_a_python_patch_release_is_the_same_software(small_store, tmp_path):
    major, minor, _ = platform.python_version_tuple()
    copy = edited_copy(
        small_store, tmp_path, lambda m: m["software"].update(python=f"{major}.{minor}.999")
    )
    create_store(copy, small_config(), 0)  # no refusal


def test_resume_under_another_version_is_refused_naming_the_package(tmp_path, capsys):
    catalogue = tmp_path / "catalogue"
    shutil.copytree(CATALOGUE / "001", catalogue / "001")
    url = tmp_path / "run.zarr"
    args = ["run", "--num-cpus", "1", "--quiet", "--catalogue", str(catalogue), "--output"]
    assert main([*args, str(url)]) == 0
    moved = edited_copy(
        url, tmp_path / "moved", lambda m: m["software"]["dependencies"].update(numpy="1.26.4")
    )
    capsys.readouterr()
    assert main([*args, str(moved), "--resume"]) == 2
    err = capsys.readouterr().err
    assert f"numpy: 1.26.4 (store) vs {np.__version__} (here)" in err
    assert "Traceback" not in err


def test_a_task_under_other_software_writes_nothing(small_store, tmp_path):
    """A worker whose node has other versions installed than the store records (a cluster
    node set up apart) fails before it writes: the store never mixes two versions."""
    copy = edited_copy(
        small_store, tmp_path, lambda m: m["software"]["dependencies"].update(scipy="1.11.0")
    )
    source = CATALOGUE / "005" / "005.urdf"
    bundle = read_bundle(str(source), str(source))
    with pytest.raises(StoreError, match="scipy: 1.11.0"):
        process_object(bundle, "005", small_config(), 0, str(copy))
    assert get_bytes(open_store(copy), commit_key("005")) is None
    assert not (copy / "objects" / "005").exists()


def test_validate_reports_commits_made_under_other_software(small_store, tmp_path):
    copy = tmp_path / "mixed.zarr"
    shutil.copytree(small_store, copy)
    store = open_store(copy)
    for oid, software in (("001", "f" * 64), ("168", "")):
        document = json.loads(get_bytes(store, commit_key(oid)))
        document["attributes"]["commit"]["software_sha256"] = software
        set_bytes(store, commit_key(oid), json.dumps(document).encode())
    problems = [str(p) for p in validate_store(copy)]
    assert len(problems) == 2, problems
    assert any("(168) record no software" in p for p in problems)
    assert any("(001) were written under software ffffffffffff" in p for p in problems)
    assert all("mixes the output of two software versions" in p for p in problems)
    assert validate_store(small_store) == []


def test_the_data_digest_leaves_out_the_software_record_and_nothing_else(small_store, tmp_path):
    reference = data_digest(small_store)
    other = edited_copy(
        small_store, tmp_path / "a", lambda m: m["software"]["dependencies"].update(numpy="9")
    )
    store = open_store(other)
    document = json.loads(get_bytes(store, commit_key("003")))
    document["attributes"]["commit"]["software_sha256"] = "0" * 64
    set_bytes(store, commit_key("003"), json.dumps(document, indent=4).encode())
    assert data_digest(other) == reference
    seeded = edited_copy(small_store, tmp_path / "b", lambda m: m.update(seed=1))
    assert data_digest(seeded) != reference
    chunk = next((small_store / "objects" / "001" / "packed").rglob("c/*"))
    changed = tmp_path / "c" / "run.zarr"
    shutil.copytree(small_store, changed)
    target = changed / chunk.relative_to(small_store)
    target.write_bytes(target.read_bytes()[:-1] + bytes([target.read_bytes()[-1] ^ 1]))
    assert data_digest(changed) != reference


def shuffled(mesh: trimesh.Trimesh, seed: int) -> trimesh.Trimesh:
    """The same triangles, vertices and faces in another order, each face's indices
    rotated (its winding kept)."""
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(mesh.vertices))
    rank = np.argsort(order)
    faces = np.roll(rank[mesh.faces][rng.permutation(len(mesh.faces))], 1, axis=1)
    return trimesh.Trimesh(mesh.vertices[order], faces, process=False)


def test_canonical_order_depends_on_the_triangles_only():
    mesh = trimesh.creation.icosphere(subdivisions=2)
    first, second = canonical_mesh(shuffled(mesh, 1)), canonical_mesh(shuffled(mesh, 2))
    assert np.array_equal(first.vertices, second.vertices)
    assert np.array_equal(first.faces, second.faces)
    assert np.isclose(first.volume, mesh.volume)  # windings kept: the volume stays positive
    assert np.all(np.diff(first.vertices[:, 0]) >= 0)


def test_a_sources_vertex_and_face_order_does_not_change_the_prepared_mesh():
    from gpnet_datagen.workers.mesh.mesh_io import RawMesh
    from gpnet_datagen.workers.mesh.prepare import prepare_mesh

    config = small_config().annotation.mesh
    mesh = trimesh.creation.capsule(height=0.05, radius=0.02, count=[12, 12])
    prepared = []
    for seed in (1, 2):
        source = shuffled(mesh, seed)
        raw = RawMesh("capsule", "<trimesh>", "0" * 64, np.ones(3), source.vertices, source.faces)
        prepared.append(prepare_mesh(raw, config, np.random.default_rng(0)))
    first, second = prepared
    assert np.array_equal(first.mesh.vertices, second.mesh.vertices)
    assert np.array_equal(first.mesh.faces, second.mesh.faces)
    assert first.scale == second.scale


def test_a_union_that_is_a_box_has_the_eight_corners_of_a_box():
    """Two overlapping boxes fuse into one box: 8 vertices and 12 triangles, no vertex left
    on the seam where they met (manifold3d 3.x left them); two that make an L prism fuse into
    its 12 corners and 20 triangles."""
    a = trimesh.creation.box(bounds=[[0, 0, 0], [2, 1, 1]])
    (box,) = fuse_pieces([a, trimesh.creation.box(bounds=[[1, 0, 0], [3, 1, 1]])], 1e-4, 1e-3)
    assert (len(box.vertices), len(box.faces)) == (8, 12)
    assert box.is_watertight and np.isclose(box.volume, 3.0, rtol=1e-3)
    assert np.allclose(box.bounds, [[0, 0, 0], [3, 1, 1]], atol=1e-4)
    (prism,) = fuse_pieces([a, trimesh.creation.box(bounds=[[1, 0, 0], [2, 2, 1]])], 1e-4, 1e-3)
    assert (len(prism.vertices), len(prism.faces)) == (12, 20)
    assert np.isclose(prism.volume, 3.0, rtol=1e-3)


def test_constraints_pin_every_dependency_inside_its_range():
    """Each runtime dependency stops below its next major release (calendar-versioned fsspec
    has none), and constraints.txt pins every one, and every dependency that can change the
    bytes, at a version its range allows."""
    import tomllib

    from packaging.requirements import Requirement

    from conftest import pinned_versions

    root = Path(__file__).resolve().parents[1]
    project = tomllib.loads((root / "pyproject.toml").read_text())["project"]
    pins = pinned_versions()
    requirements = [Requirement(r) for r in project["dependencies"]]
    names = {r.name.lower() for r in requirements}
    assert set(BYTE_DEPENDENCIES) <= names
    for requirement in requirements:
        name = requirement.name.lower()
        assert name in pins, f"constraints.txt pins no {name}"
        assert requirement.specifier.contains(pins[name]), (name, pins[name])
        if name != "fsspec":
            assert any(s.operator == "<" for s in requirement.specifier), name


def test_the_readme_commands_install_the_pins_and_ci_runs_the_test_command():
    root = Path(__file__).resolve().parents[1]
    readme = (root / "README.md").read_text()
    quick = readme.split("## Quick start")[1].split("\n## ")[0]
    commands = [line for line in quick.splitlines() if line.startswith("pip install")]
    assert len(commands) == 2 and all("-c constraints.txt" in c for c in commands), commands
    ci = (root / ".ci" / "run").read_text().splitlines()
    assert commands[1] in ci, "CI must run exactly the README's test command"


def test_a_damaged_commit_still_has_a_data_digest_and_changes_it(small_store, tmp_path):
    damaged = tmp_path / "damaged.zarr"
    shutil.copytree(small_store, damaged)
    (damaged / commit_key("003")).write_bytes(b"{not json")
    assert data_digest(damaged) != data_digest(small_store)  # no traceback: validate says why


def test_what_moved_from_the_pins_is_named_the_byte_dependencies_first():
    from conftest import CONSTRAINTS
    from gpnet_datagen.storage.software import moved_from, pinned_versions

    pins = pinned_versions(CONSTRAINTS.read_text())
    # the suite runs under the pins (extras such as torch add distributions of their own)
    assert not set(moved_from(pins)) & set(BYTE_DEPENDENCIES)
    pins["pyyaml"], pins["numpy"] = "0.1", "0.0"
    del pins["zarr"]
    moved = moved_from(pins)
    assert list(moved)[:2] == ["numpy", "zarr"]  # BYTE_DEPENDENCIES' order, then the rest
    assert moved["numpy"] == ("0.0", np.__version__)
    assert moved["zarr"][0] == "not pinned" and "pyyaml" in moved
