"""Names from outside: catalogue names that are not store keys, URDF meshes outside the URDF's
folder, and credentials, which no store, manifest, summary or log may hold."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
import trimesh

from conftest import CATALOGUE, kill_all, moto_s3, processes_under
from gpnet_datagen.datagen.catalogue import object_ids, resolve_catalogue
from gpnet_datagen.schemas import MeshError
from gpnet_datagen.storage.layout import check_object_ids
from gpnet_datagen.workers.mesh.mesh_io import parse_bundle, read_bundle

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


# --- end to end: a catalogue of bad names into a local store and into S3 -----------------

KEY, SECRET = "AKIADATAGENNAMES7Q3X", "dAtAgEn/sEcReT+must-never-leak-4e1f9a0c"  # moto takes any
CONFIG = """\
annotation: {sampling: {target_grasps: 20}, stable_poses: {max_poses: 2}}
cameras: {views_per_pose: 2}
"""
TRIANGLE = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"  # rejected at once: no compute to speak of


def snapshot(root: Path, leave_out: Path) -> dict[str, tuple[int, int]]:
    """Every file and folder under ``root`` but ``leave_out``: a file's size and mtime (a
    folder's name only: the store's parent gains the store)."""
    out = {}
    for path in root.rglob("*"):
        if path == leave_out or leave_out in path.parents:
            continue
        info = path.lstat()
        out[str(path.relative_to(root))] = (
            (0, 0) if path.is_dir() else (info.st_size, info.st_mtime_ns)
        )
    return out


@pytest.fixture(scope="module")
def nasty(tmp_path_factory):
    """A catalogue of names that are no store keys, and of URDFs whose mesh (a good one)
    lies outside their folder; returns (the folder, the folder it lies in, the config)."""
    root = tmp_path_factory.mktemp("names")
    folder = root / "catalogue" / "nasty"
    good = folder / "tasse à café (1)"
    good.mkdir(parents=True)
    shutil.copy(CATALOGUE / "001" / "001.obj", good / "tasse à café (1).obj")
    urdf = (CATALOGUE / "001" / "001.urdf").read_text().replace("001.obj", "tasse à café (1).obj")
    (good / "tasse à café (1).urdf").write_text(urdf)
    for name in ("Mug.obj", "mug.obj", "scene-000001.obj", "..hidden.obj", "new\nline.obj"):
        (folder / name).write_text(TRIANGLE)
    (folder / ("z" * 200 + ".obj")).write_text(TRIANGLE)
    secret = root / "outside" / "secret.obj"
    secret.parent.mkdir()
    trimesh.creation.box((0.05, 0.06, 0.07)).export(secret)
    urdf_naming(folder / "escape" / "escape.urdf", "../../../outside/secret.obj")
    urdf_naming(folder / "absolute" / "absolute.urdf", str(secret))
    config = root / "small.yaml"
    config.write_text(CONFIG)
    (root / "out").mkdir()
    return folder, root, config


EXPECTED = {  # id: reason ("" for an annotated object)
    "tasse___caf___1_": "",
    "escape": "unsafe_path",
    "absolute": "unsafe_path",
    "scene-000001-object": "*",
    "hidden": "*",
    "new_line": "*",
    "z" * 128: "*",
}


@pytest.fixture(scope="module")
def s3_names():
    """A moto S3 server on loopback with a bucket ``names``; yields its endpoint."""
    with moto_s3({"AWS_ACCESS_KEY_ID": KEY, "AWS_SECRET_ACCESS_KEY": SECRET}, "names") as endpoint:
        yield endpoint


def bucket(endpoint: str):
    import s3fs

    return s3fs.S3FileSystem(key=KEY, secret=SECRET, client_kwargs={"endpoint_url": endpoint})


@pytest.fixture(scope="module")
def nasty_runs(nasty, s3_names):
    """The nasty catalogue into a local store and, beside it, into S3 with credentials of
    its own in the driver's environment; yields (local: its result, store, the folder's
    listing before; S3: its result, store URL, the Ray temp folder of its run)."""
    from test_cluster import Driver

    folder, root, config = nasty
    store = root / "out" / "nasty.zarr"
    before = snapshot(root, store)
    common = ["run", "--catalogue", str(folder), "--config", str(config), "-q"]
    common += ["--num-cpus", "1", "--max-objects", "9"]
    logs = root.parent / f"{root.name}-logs"
    logs.mkdir()
    url = "s3://names/nasty.zarr"
    aws = {"AWS_ACCESS_KEY_ID": KEY, "AWS_SECRET_ACCESS_KEY": SECRET}
    local = Driver(logs, "local", *common, "--output", str(store))
    remote = Driver(logs, "s3", *common, "--output", url, "--endpoint-url", s3_names, extra=aws)
    try:
        yield (local.result(), store, before), (remote.result(), url, Path(remote.ray_temp))
    finally:
        for driver in (local, remote):
            driver.stop()


def commits_of(url: str, **options) -> dict[str, tuple[str, str, str]]:
    from gpnet_datagen.storage.reader import open_dataset

    return {c.id: (c.status, c.reason, c.source) for c in open_dataset(url, **options).commits}


def test_a_catalogue_of_bad_names_writes_only_inside_its_store(nasty, nasty_runs):
    """Names that are no store keys get safe ids (the name kept as the source), the URDFs
    whose mesh lies outside their folder fail as unsafe_path, and nothing outside the store
    changes: the folder holding the catalogue, the outside mesh and the store is as it was."""
    from gpnet_datagen.storage.checks.validate import validate_store

    folder, root, _ = nasty
    (result, store, before), _ = nasty_runs
    assert result.returncode == 0, result.stderr
    assert snapshot(root, store) == before
    commits = commits_of(str(store))
    assert len(commits) == 9 and validate_store(store) == []
    own = folder / "tasse à café (1)" / "tasse à café (1).obj"  # the URDF's mesh, beside it
    sources = {str(p) for p in folder.rglob("*") if p.suffix in (".obj", ".urdf") and p != own}
    assert {source for _, _, source in commits.values()} == sources  # each name kept
    for oid, reason in EXPECTED.items():
        status, got, _ = commits[oid]
        assert (status, got if reason != "*" else "*") == ("ok" if not reason else "failed", reason)
    assert sorted(i.lower()[:4] for i in commits if i.lower().startswith("mug-")) == ["mug-"] * 2
    for path in store.rglob("*"):  # every file of the store a zarr key of safe names
        assert set(str(path.relative_to(store))) <= set(SAFE + "/"), path


def test_no_credential_reaches_the_store_the_summary_or_the_logs(nasty_runs, s3_names):
    """The run into S3 had its credentials in its environment: none of the bucket's keys and
    bytes (the store, its manifest, its commits), the summary it printed, ``datagen info
    --json``, nor its Ray session's logs hold them."""
    _, (result, url, ray_temp) = nasty_runs
    assert result.returncode == 0, result.stderr
    fs = bucket(s3_names)
    keys = fs.find("names")
    assert keys and all(k.startswith("names/nasty.zarr/") for k in keys)  # only the store
    assert "names/nasty.zarr/zarr.json" in keys  # the manifest
    env = os.environ | {"AWS_ACCESS_KEY_ID": KEY, "AWS_SECRET_ACCESS_KEY": SECRET}
    info = subprocess.run(
        [sys.executable, "-m", "gpnet_datagen.datagen.cli", "info", url, "--json"]
        + ["--endpoint-url", s3_names],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert info.returncode == 0 and json.loads(info.stdout)["objects_ok"] == 1, info.stderr
    logs = [p for p in ray_temp.rglob("*") if p.is_file() and not p.is_symlink()]
    assert any("session_" in str(p) for p in logs)  # the session's logs were searched
    searched = {f"s3://{k}": fs.cat_file(k) for k in keys}
    searched |= {"stdout": result.stdout.encode(), "stderr": result.stderr.encode()}
    searched |= {"info": info.stdout.encode() + info.stderr.encode()}
    searched |= {str(p): p.read_bytes() for p in logs if p.stat().st_size < 200_000_000}
    for secret in (KEY, SECRET):
        leaked = [name for name, data in searched.items() if secret.encode() in data]
        assert not leaked, f"{secret[:4]}... found in {leaked}"


# --- a full disk: a local store on a small tmpfs that fills mid-run --------------------------

FULL_DISK = """\
set -u
mount -t tmpfs -o size={size}k tmpfs {disk} || exit 90
head -c {filler}k /dev/zero > {disk}/filler || exit 91
{cli} run {args} > {logs}/full.out 2> {logs}/full.err; echo $? > {logs}/full.rc
cp -a {store} {logs}/stopped.zarr
rm {disk}/filler
{cli} run {args} --resume > {logs}/resume.out 2> {logs}/resume.err; echo $? > {logs}/resume.rc
cp -a {store} {logs}/resumed.zarr
"""  # the stores are copied out to be read here: the tmpfs is seen in its namespace only


def tmpfs_bytes(folder: Path) -> int:
    """What the files under ``folder`` take on a tmpfs: whole 4 KiB pages (its folders take
    none)."""
    return sum(-(-p.stat().st_size // 4096) * 4096 for p in folder.rglob("*") if p.is_file())


def test_a_full_disk_stops_the_run_with_one_line_and_resume_finishes_the_same_store(
    four_objects, mini_of_four, tmp_path
):
    """A store on a tmpfs sized (from the undisturbed run's files) to hold any two of the
    three annotated objects but never the three: the run stops with exit status 3 and one
    line naming the store and its free space; what it committed validates; once a filler
    file is removed, ``--resume`` gives the undisturbed run's data digest. In a mount
    namespace of its own (``unshare -m``): the tmpfs goes with it."""
    from gpnet_datagen.storage.checks.data_digest import data_digest
    from gpnet_datagen.storage.checks.validate import validate_store
    from gpnet_datagen.storage.reader import open_dataset

    if os.geteuid() != 0:
        pytest.fail("the full-disk test mounts a tmpfs in its own namespace: run it as root")
    reference = Path(mini_of_four[0])
    sizes = sorted(
        sum(tmpfs_bytes(reference / g / c.id) for g in ("objects", "scenes", "commits"))
        for c in open_dataset(reference).objects
    )
    assert len(sizes) == 3
    room = tmpfs_bytes(reference) + 4096 - sizes[0] // 2  # 4096: the run's lease
    disk, logs = tmp_path / "disk", tmp_path / "logs"
    disk.mkdir()
    logs.mkdir()
    store = disk / "x.zarr"
    cli = f"{sys.executable} -m gpnet_datagen.datagen.cli"
    args = f"--num-cpus 2 --quiet --catalogue {four_objects} --output {store}"
    filler = 1024  # kB
    script = FULL_DISK.format(
        size=-(-room // 1024) + filler,
        disk=disk,
        filler=filler,
        cli=cli,
        args=args,
        store=store,
        logs=logs,
    )
    ray_temp = tempfile.mkdtemp(prefix="rayn-", dir="/tmp")  # names its Ray's processes
    env = os.environ | {"RAY_TMPDIR": ray_temp, "RAY_USAGE_STATS_ENABLED": "0"}
    try:
        shell = subprocess.run(
            ["unshare", "-m", "--propagation", "private", "sh", "-c", script],
            env=env,
            capture_output=True,
            text=True,
            timeout=600,
        )
    finally:
        kill_all(processes_under(ray_temp))  # any its runs left behind, by their ids
        shutil.rmtree(ray_temp, ignore_errors=True)
    assert shell.returncode == 0, shell.stdout + shell.stderr
    said = (logs / "full.err").read_text()
    assert (logs / "full.rc").read_text().strip() == "3", said
    lines = [line for line in said.splitlines() if line.startswith("datagen:")]
    assert len(lines) == 1 and "Traceback" not in said, said
    pattern = rf"datagen: the store {re.escape(str(store))} is full \((\d+(\.\d)? [kMG]?B) "
    assert re.fullmatch(
        pattern + r"free on its filesystem\): free space and run again "
        r"with --resume",
        lines[0],
    ), lines[0]
    assert validate_store(logs / "stopped.zarr") == []
    committed = {c.id for c in open_dataset(logs / "stopped.zarr").objects}
    assert 1 <= len(committed) <= 2, committed  # it did stop mid-run
    assert (logs / "resume.rc").read_text().strip() == "0", (logs / "resume.err").read_text()
    assert data_digest(logs / "resumed.zarr") == data_digest(reference)
