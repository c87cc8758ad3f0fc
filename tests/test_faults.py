"""Faults injected for real on a local Ray: killed workers and drivers, bad inputs."""

from __future__ import annotations

import shlex
import shutil
import struct
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from conftest import CATALOGUE, driver_command, kill_driver_after
from gpnet_datagen.datagen.cli import main
from gpnet_datagen.storage.checks.validate import validate_store
from gpnet_datagen.storage.info import store_info
from gpnet_datagen.storage.reader import open_dataset
from gpnet_datagen.storage.store import open_store


def run_cli(*args: str) -> int:
    return main(["run", "--num-cpus", "2", "--quiet", *args])


def same_store(a: str, b: str) -> None:
    """The two stores hold the same objects and, array by array, the same views."""
    x, y = open_dataset(a), open_dataset(b)
    assert [(c.id, c.status, c.views) for c in x.commits] == [
        (c.id, c.status, c.views) for c in y.commits
    ]
    assert [c.arrays for c in x.objects] == [c.arrays for c in y.objects]  # SHA-256 per array
    for i in range(len(x)):
        p, q = x[i], y[i]
        np.testing.assert_array_equal(p.depth, q.depth)
        for name in p.labels:
            np.testing.assert_array_equal(p.labels[name], q.labels[name])


@pytest.fixture(scope="module")
def catalogue(four_objects) -> Path:
    return four_objects


@pytest.fixture(scope="module")
def undisturbed(mini_of_four) -> str:
    """The undisturbed run of the catalogue on two workers (the driver's tests read it too:
    made once, conftest); no test here changes it."""
    return mini_of_four[0]


@pytest.mark.parametrize("phase", ["annotated", "writing"])
def test_a_worker_killed_mid_task_is_retried_and_loses_nothing(
    catalogue, undisturbed, own_ray, tmp_path, monkeypatch, capsys, phase
):
    marker = tmp_path / "died"
    monkeypatch.setenv("DATAGEN_FAULT", f"001:{phase}:{marker}")
    url = str(tmp_path / "faulty.zarr")
    assert run_cli("--catalogue", str(catalogue), "--output", url) == 0
    assert marker.exists()  # the worker did die once
    assert "retried because a node died: 0, a worker died: 1," in capsys.readouterr().out
    assert validate_store(url) == []
    same_store(url, undisturbed)


def test_a_killed_driver_resumes_without_recomputing(catalogue, undisturbed, held_ray, tmp_path):
    url = str(tmp_path / "killed.zarr")
    command = driver_command(catalogue, url)
    committed = kill_driver_after(command, Path(url) / "commits", 2, 120)
    assert 2 <= committed < 4
    from gpnet_datagen.datagen.catalogue import object_ids, resolve_catalogue
    from gpnet_datagen.datagen.driver import run
    from gpnet_datagen.datagen.presets import build_config

    sources = resolve_catalogue(str(catalogue)).entries
    summary = run(
        sources,
        object_ids(sources),
        build_config("mini", None),
        0,
        url,
        resume=True,
        num_cpus=2,
        progress=False,
    )
    assert summary.objects.skipped == committed  # committed objects were not computed again
    assert summary.objects.ok + summary.objects.failed == 4 - committed
    assert validate_store(url) == []
    same_store(url, undisturbed)


OTHER_HOST = "datagen-other-host"


def on_another_host(command: list[str]) -> list[str]:
    """``command`` as on another host: in namespaces of its own, a hostname (UTS), a process
    tree (PID: its processes are unseen here, and its first one is pid 1), mounts (for its
    /proc) and a network stack (its Ray's ports on a loopback of its own); the disk is
    shared, as a store on NFS or S3 is."""
    inside = f"ip link set lo up && hostname {OTHER_HOST} && exec {shlex.join(command)}"
    return ["unshare", "-u", "-p", "-f", "-m", "-n", "--mount-proc", "sh", "-c", inside]


def test_a_driver_lost_with_its_host_is_waited_for_then_resumed(
    catalogue, undisturbed, held_ray, tmp_path, capsys
):
    """A driver on another host, SIGKILLed mid-run with its whole process tree: a driver here
    cannot see its process, so it is refused while the lease is fresh, and after the lease's
    timeout (``--lease-timeout``, the holder's) ``--resume`` finishes the run."""
    from gpnet_datagen.datagen.lease import lease_record

    url = str(tmp_path / "host-lost.zarr")
    command = on_another_host([*driver_command(catalogue, url), "--lease-timeout", "10"])
    committed = kill_driver_after(command, Path(url) / "commits", 1, 120)
    assert 1 <= committed < 4
    record = lease_record(open_store(url))
    assert record is not None and record["host"] == OTHER_HOST and record["timeout"] == 10
    assert record["pid"] == 1  # the first process of a process tree of its own
    common = ["--catalogue", str(catalogue), "--output", url, "--resume"]
    assert run_cli(*common) == 2  # its lease is fresh: at most 2.5 s old
    err = capsys.readouterr().err
    assert f"another run (pid {record['pid']} on {OTHER_HOST}) is writing this store" in err
    time.sleep(max(0.0, float(record["renewed"]) + 10.5 - time.time()))  # bounded: 10.5 s
    assert run_cli(*common) == 0
    out = capsys.readouterr().out
    assert f"{'already committed':<22}{committed:>10}" in out  # none computed again
    assert validate_store(url) == []
    digest = store_info(url, with_digest=True)["data_sha256"]
    assert digest == store_info(undisturbed, with_digest=True)["data_sha256"]


def test_same_seed_same_store_other_seed_other_store(catalogue, undisturbed, held_ray, tmp_path):
    other = str(tmp_path / "seed1.zarr")
    assert run_cli("--catalogue", str(catalogue / "001"), "--output", other, "--seed", "1") == 0
    a, b = open_dataset(undisturbed), open_dataset(other)
    k = [c.id for c in a.objects].index("001")
    assert a.objects[k].checksum == b.objects[0].checksum
    contacts = "objects/001/grasps/contacts"
    assert a.objects[k].arrays[contacts] != b.objects[0].arrays[contacts]


def bad_catalogue(folder: Path) -> dict[str, str]:
    """Broken inputs next to a good one; returns object id -> expected reason."""
    folder.mkdir()
    shutil.copytree(CATALOGUE / "168", folder / "nan")
    shutil.copytree(CATALOGUE / "000", folder / "good")
    (folder / "empty.obj").write_bytes(b"")
    whole = trimesh.exchange.obj.export_obj(trimesh.creation.icosphere(3))
    (folder / "truncated.obj").write_text(whole[: int(len(whole) * 0.7)])  # cut mid-faces
    (folder / "noise.obj").write_bytes(np.random.default_rng(0).bytes(4096))
    (folder / "triangle.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    sphere = trimesh.creation.icosphere(2)
    bowl = trimesh.Trimesh(sphere.vertices, sphere.faces[sphere.triangles_center[:, 2] < 0.3])
    bowl.export(folder / "bowl.stl")
    trimesh.creation.box((1e-5, 1.2e-5, 1.4e-5)).export(folder / "micro.stl")
    trimesh.creation.box((10.0, 12.0, 14.0)).export(folder / "huge.stl")
    _write_big_stl(folder / "big.stl", 1_100_000)  # past max_faces, 1 M
    (folder / "points.xyz").write_text("0 0 0\n")
    (folder / "gone.obj").symlink_to(folder / "nowhere.obj")
    (folder / "folder.obj").mkdir()  # unreadable as a file
    (folder / "lost.urdf").write_text(
        '<robot name="l"><link name="l"><visual><geometry><mesh filename="lost.obj"/>'
        "</geometry></visual></link></robot>"
    )
    return {
        "168": "non_finite_vertices",
        "empty": "no_faces",
        "truncated": "not_watertight",
        "noise": "no_faces",
        "triangle": "non_positive_volume",
        "bowl": "not_watertight",
        "micro": "scale_out_of_range",
        "big": "too_many_faces",
        "gone": "missing_file",
        "folder": "unreadable",
        "lost": "missing_file",
    }


def _write_big_stl(path: Path, faces: int) -> None:
    """A binary STL of ``faces`` small triangles (a mesh past the 1 M-face bound without a
    Python call per face)."""
    rng = np.random.default_rng(1)
    record = np.zeros(faces, dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    record["v"] = rng.uniform(0, 1, (faces, 3, 3)).astype(np.float32)
    with path.open("wb") as f:
        f.write(b"\0" * 80 + struct.pack("<I", faces))
        f.write(record.tobytes())


def test_bad_inputs_are_recorded_with_their_reason_and_the_rest_succeeds(held_ray, tmp_path):
    folder = tmp_path / "bad"
    expected = bad_catalogue(folder)
    url = str(tmp_path / "bad.zarr")
    main(
        [
            "run",
            "--num-cpus",
            "2",
            "--quiet",
            "--catalogue",
            str(folder),
            "--output",
            url,
            "--max-objects",
            "100",
        ]
    )
    info = store_info(url)
    reasons = {f["object"]: f["reason"] for f in info["failures"]}
    assert reasons == expected
    ok = {c.id for c in open_dataset(url).objects}
    assert ok == {"000", "huge"}  # the 10 m box is rescaled like any other
    assert validate_store(url) == []
    ds = open_dataset(url)
    record = ds.object_group("huge").attrs["record"]
    assert record["scale"] == pytest.approx(record["width"] / 10.0)
    # a folder lists only mesh and URDF files; a file named on its own is tried and recorded
    single = str(tmp_path / "single.zarr")
    assert run_cli("--catalogue", str(folder / "points.xyz"), "--output", single) == 0
    reasons = {f["object"]: f["reason"] for f in store_info(single)["failures"]}
    assert reasons["points"] == "unsupported_format"


def test_unusable_outputs_are_refused_before_anything_runs(tmp_path, capsys):
    inside_a_file = tmp_path / "plain.txt"
    inside_a_file.write_text("x")
    assert run_cli("--output", str(inside_a_file / "run.zarr"), "--max-objects", "1") == 2
    assert run_cli("--output", "/proc/datagen-run.zarr", "--max-objects", "1") == 2
    err = capsys.readouterr().err
    assert err.count("datagen:") == 2


def test_a_task_that_dies_while_writing_leaves_nothing_visible(
    catalogue, own_ray, tmp_path, monkeypatch
):
    from gpnet_datagen.datagen.catalogue import object_ids, resolve_catalogue
    from gpnet_datagen.datagen.driver import run
    from gpnet_datagen.datagen.presets import build_config

    marker = tmp_path / "died"
    monkeypatch.setenv("DATAGEN_FAULT", f"001:writing:{marker}")
    url = str(tmp_path / "partial.zarr")
    sources = resolve_catalogue(str(catalogue / "001")).entries
    summary = run(
        sources,
        object_ids(sources),
        build_config("mini", None),
        0,
        url,
        num_cpus=1,
        progress=False,
        max_retries=0,
    )
    assert marker.exists() and [oid for oid, _ in summary.errors] == ["001"]
    assert (Path(url) / "objects" / "001").is_dir()  # half of its arrays are on disk...
    assert len(open_dataset(url)) == 0  # ...but no reader sees them
    assert store_info(url)["objects_ok"] == 0 and validate_store(url) == []
