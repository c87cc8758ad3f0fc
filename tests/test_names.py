"""Names from outside: catalogue names that are not store keys, URDF meshes outside the URDF's
folder, and credentials, which no store, manifest, summary or log may hold."""

from __future__ import annotations

import errno
import hashlib
import os
import shutil
from pathlib import Path

import pytest
import trimesh

from conftest import CATALOGUE
from gpnet_datagen.datagen.catalogue import object_ids, resolve_catalogue
from gpnet_datagen.schemas import MeshError
from gpnet_datagen.storage.layout import check_object_ids
from gpnet_datagen.workers.mesh_io import parse_bundle, read_bundle

SAFE = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._-"


def tag(name: str) -> str:
    return hashlib.sha256(name.encode()).hexdigest()[:8]


def test_names_that_are_not_store_keys_are_mapped_to_safe_ids():
    """Every id is a zarr key name (letters, digits, '.', '_', '-'; never '.', '..', '/',
    hidden or '__'), unique even ignoring case, the same for the same names; names that only
    case or cleaning tell apart keep their stems with a hash of the name."""
    names = [
        "../../etc/passwd.obj",
        "meshes/../..obj",
        "s3://bucket/a b/tasse à café (1).obj",
        "/abs/new\nline.stl",
        "/abs/Mug.obj",
        "/abs/mug.obj",
        "/abs/__init__.obj",
        "x/scene-000001.obj",
        "y/" + "z" * 200 + ".ply",
        "q/a b.obj",
        "q/a_b.obj",
        "p/a b.obj",
    ]
    ids = object_ids(names)
    check_object_ids(ids)
    for i in ids:
        assert set(i) <= set(SAFE) and i[0].isalnum() and len(i) <= 128, i
    assert len({i.lower() for i in ids}) == len(names)
    assert ids[:8] == [
        "passwd",
        "object",
        "tasse___caf___1_",
        "new_line",
        f"Mug-{tag('/abs/Mug.obj')}",
        f"mug-{tag('/abs/mug.obj')}",
        "init__",
        "scene-000001-object",
    ]
    assert ids[8] == "z" * 128
    # q/a b and q/a_b clean up alike whatever the depth; p/a b meets neither then
    assert ids[9:] == [f"a_b-{tag('q/a b.obj')}", f"a_b-{tag('q/a_b.obj')}", "a_b"]
    assert object_ids(names[::-1]) == ids[::-1]  # the same names, the same ids
    default = resolve_catalogue(None).entries
    assert object_ids(default) == [Path(e.source).stem for e in default]  # unchanged: 000...


@pytest.mark.parametrize(
    ("ids", "said"),
    [
        (["..", "a"], "'..' is not a safe store name"),
        (["a/b"], "'a/b' is not a safe store name"),
        (["__meta"], "'__meta' is not a safe store name"),
        ([""], "'' is not a safe store name"),
        (["x" * 129], "is not a safe store name"),
        (["scene-000003"], "'scene-000003' has the form of a clutter scene's id"),
        (["a", "a"], "'a' is given twice"),
        (["Mug", "mug"], "'Mug' and 'mug' differ only in case"),
    ],
)
def test_ids_given_to_a_run_are_refused_by_name_before_anything_starts(ids, said, tmp_path):
    from gpnet_datagen.datagen.driver import run
    from gpnet_datagen.schemas.config import RunConfig

    with pytest.raises(ValueError) as refused:
        check_object_ids(ids)
    assert said in str(refused.value)
    entries = resolve_catalogue(str(CATALOGUE / "000")).entries * len(ids)
    url = tmp_path / "x.zarr"
    with pytest.raises(ValueError) as refused:  # before Ray: nothing started, nothing written
        run(entries, ids, RunConfig(), 0, str(url), num_cpus=1, progress=False)
    assert said in str(refused.value) and not url.exists()


def test_a_source_whose_name_is_not_utf8_is_refused_naming_it(tmp_path):
    folder = tmp_path / "odd"
    folder.mkdir()
    shutil.copy(CATALOGUE / "000" / "000.obj", folder / "good.obj")
    (folder / os.fsdecode(b"caf\xe9.obj")).write_bytes(b"v 0 0 0\n")
    with pytest.raises(ValueError, match=r"not UTF-8: .*caf\\xe9\.obj"):
        resolve_catalogue(str(folder))
    (folder / os.fsdecode(b"caf\xe9.obj")).rename(folder / os.fsdecode(b"notes\xe9.txt"))
    listed = resolve_catalogue(str(folder))  # a skipped file's name is only shown: escaped
    assert listed.skipped == [f"{folder}/notes\\xe9.txt"]


def urdf_naming(path: Path, mesh: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    geometry = f'<geometry><mesh filename="{mesh}"/></geometry>'
    path.write_text(
        f'<robot name="r"><link name="l"><visual>{geometry}</visual>'
        f"<collision>{geometry}</collision></link></robot>"
    )
    return path


@pytest.fixture
def secret(tmp_path) -> Path:
    """A good mesh outside every catalogue folder of these tests."""
    path = tmp_path / "outside" / "secret.obj"
    path.parent.mkdir()
    trimesh.creation.box((0.05, 0.06, 0.07)).export(path)
    return path


@pytest.mark.parametrize(
    ("mesh", "said"),
    [
        ("../../outside/secret.obj", "leaves the URDF's folder"),
        ("sub/../../../outside/secret.obj", "leaves the URDF's folder"),
        ("{secret}", "is an absolute path"),
        ("file://{secret}", "is an absolute path"),
        ("s3://bucket/secret.obj", "is a URL"),
    ],
)
def test_a_urdf_mesh_outside_the_urdf_folder_is_refused_and_never_read(
    tmp_path, secret, mesh, said
):
    urdf = urdf_naming(tmp_path / "catalogue" / "r" / "r.urdf", mesh.format(secret=secret))
    bundle = read_bundle(str(urdf), str(urdf))
    assert bundle.mesh is None and bundle.complete()  # nothing read: a verdict, not a retry
    with pytest.raises(MeshError) as refused:
        parse_bundle(bundle, "r")
    assert refused.value.reason == "unsafe_path"
    assert said in str(refused.value) and mesh.format(secret=secret).removeprefix("file://") in str(
        refused.value
    )


@pytest.mark.parametrize("mesh", ["secret.obj", "./secret.obj", "sub/../secret.obj", "m/s.obj"])
def test_a_urdf_mesh_in_the_urdf_folder_or_below_is_read(tmp_path, secret, mesh):
    folder = tmp_path / "catalogue" / "r"
    urdf = urdf_naming(folder / "r.urdf", mesh)
    (folder / mesh.replace("sub/../", "")).parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(secret, folder / mesh.replace("sub/../", ""))
    raw = parse_bundle(read_bundle(str(urdf), str(urdf)), "r")
    assert len(raw.faces) == 12


def test_a_full_disk_is_found_behind_a_task_error_and_said_with_the_free_space(tmp_path):
    from gpnet_datagen.storage.store import disk_full
    from gpnet_datagen.storage.writer import store_full

    class TaskError(Exception):  # as Ray's RayTaskError: the task's exception as ``cause``
        def __init__(self, cause: BaseException) -> None:
            super().__init__("task failed")
            self.cause = cause

    full = OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "x.zarr" / "k"))
    try:
        try:
            raise full
        except OSError as err:
            raise RuntimeError("while writing") from err
    except RuntimeError as chained:
        assert disk_full(TaskError(chained)) is full
    assert disk_full(TaskError(OSError(errno.EACCES, "denied"))) is None
    said = str(store_full(tmp_path / "x.zarr", full))
    assert said.startswith(f"the store {tmp_path / 'x.zarr'} is full (")
    assert "free on its filesystem): free space and run again with --resume" in said
    elsewhere = OSError(errno.ENOSPC, "No space left on device", "/elsewhere/tmp/p.urdf")
    assert "no space left to write /elsewhere/tmp/p.urdf" in str(store_full("s", elsewhere))
