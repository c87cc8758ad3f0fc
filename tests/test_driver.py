"""`datagen run` on a real local Ray: end to end, resume, refusals."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import descendants, driver_command, kill_all
from gpnet_datagen.datagen.cli import main
from gpnet_datagen.datagen.lease import Lease
from gpnet_datagen.schemas import MeshError
from gpnet_datagen.storage.info import store_info
from gpnet_datagen.storage.reader import open_dataset
from gpnet_datagen.storage.store import open_store
from gpnet_datagen.workers.mesh.mesh_io import read_bundle

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")


@pytest.fixture(scope="module")
def catalogue(four_objects) -> Path:
    """Four default-catalogue objects, one of them the NaN-vertex mesh."""
    return four_objects


def run_cli(*args: str) -> int:
    return main(["run", "--num-cpus", "2", "--quiet", *args])


def arrays(url) -> dict[str, np.ndarray]:
    ds = open_dataset(url)
    out = {}
    for i in range(len(ds)):
        sample = ds[i]
        out[f"{i}/depth"] = sample.depth
        out.update({f"{i}/{k}": v for k, v in sample.labels.items()})
    return out


@pytest.fixture(scope="module")
def mini(mini_of_four):
    """A mini run of the four objects on two workers: (store URL, what the run printed); the
    faults' tests compare with the same run (made once, conftest)."""
    return mini_of_four


def copy_of(url: str, folder: Path) -> str:
    """A copy of a finished store, to be changed by one test alone."""
    target = folder / Path(url).name
    shutil.copytree(url, target)
    return str(target)


def test_mini_run_end_to_end_then_validate(catalogue, mini, tmp_path):
    url, out = mini
    assert "rejected 168: non_finite_vertices" in out and f"store: {url}" in out
    info = store_info(url)
    assert info["objects_ok"] == 3 and info["objects_failed"] == 1
    assert info["views"] == sum(c.views for c in open_dataset(url).objects) > 0
    manifest = open_dataset(url).manifest
    assert manifest.config.cameras.views_per_pose == 5
    assert manifest.config.annotation.sampling.target_grasps == 50
    assert main(["validate", url]) == 0
    # the same run with one worker gives the same arrays: seeds follow the objects
    other = str(tmp_path / "one.zarr")
    assert (
        main(
            ["run", "--num-cpus", "1", "--quiet", "--catalogue", str(catalogue), "--output", other]
        )
        == 0
    )
    a, b = arrays(url), arrays(other)
    assert a.keys() == b.keys()
    assert all(np.array_equal(a[k], b[k]) for k in a)


def test_resume_after_a_stopped_run(catalogue, mini, tmp_path):
    url = str(tmp_path / "resume.zarr")
    command = driver_command(catalogue, url)
    # started from a background job, this process may have inherited SIGINT ignored, and the
    # driver with it: it would never see the Ctrl-C. It gets the default disposition here.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        driver = subprocess.Popen(
            command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True
        )
    finally:
        signal.signal(signal.SIGINT, previous)
    commits = Path(url) / "commits"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list(commits.glob("*/zarr.json"))) < 1:
        time.sleep(0.02)  # the objects take well under a second each: stop at the first
    tree = descendants(driver.pid)
    # a loaded machine: once on CI the workers, in the driver's process group, took the
    # Ctrl-C first and the run recorded their task errors and ended with status 1
    load = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        os.killpg(driver.pid, signal.SIGINT)  # the user presses Ctrl-C
        _, said = driver.communicate(timeout=60)
    finally:
        kill_all([p.pid for p in load])
        for p in load:
            p.wait()
    kill_all(tree)  # whatever of its Ray processes did not stop with it
    # one line, the shell's status for an interrupt, every time
    assert driver.returncode == 130, said
    assert b"interrupted" in said and b"Traceback" not in said, said
    done = len(list(commits.glob("*/zarr.json")))
    assert 1 <= done < 4
    # rerunning without --resume refuses; with it, only the rest is computed
    assert run_cli("--catalogue", str(catalogue), "--output", url) == 2
    assert run_cli("--catalogue", str(catalogue), "--output", url, "--resume") == 0
    assert store_info(url)["objects_ok"] + store_info(url)["objects_failed"] == 4
    a, b = arrays(url), arrays(mini[0])  # an undisturbed run of the same catalogue
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_changed_config_is_refused_naming_the_reason(catalogue, mini, tmp_path, capsys):
    url = copy_of(mini[0], tmp_path)
    changed = tmp_path / "changed.yaml"
    changed.write_text("cameras:\n  views_per_pose: 2\n")
    code = run_cli(
        "--catalogue", str(catalogue), "--output", url, "--resume", "--config", str(changed)
    )
    assert code == 2 and "config" in capsys.readouterr().err


def test_a_second_run_on_the_same_output_refuses(catalogue, mini, tmp_path, capsys):
    url = copy_of(mini[0], tmp_path)
    lease = Lease(open_store(url))
    lease.acquire()  # a live run holds the store
    try:
        code = run_cli("--catalogue", str(catalogue), "--output", url, "--resume")
        assert code == 2 and "another run" in capsys.readouterr().err
    finally:
        lease.release()


def test_a_run_on_a_complete_store_says_it_is_complete_and_resume_would_do_nothing(
    catalogue, mini, tmp_path, capsys
):
    url = copy_of(mini[0], tmp_path)
    assert run_cli("--catalogue", str(catalogue), "--output", url) == 2
    err = capsys.readouterr().err
    assert "already holds a complete run (4 objects of 4 committed)" in err, err
    assert "--resume would compute nothing" in err
    shutil.rmtree(Path(url) / "commits" / "003")
    assert run_cli("--catalogue", str(catalogue), "--output", url) == 2
    err = capsys.readouterr().err
    assert "an unfinished run (3 objects of 4 committed); pass --resume" in err, err


def test_a_folder_with_a_users_lease_folder_is_refused_and_left_as_it_was(
    catalogue, tmp_path, capsys
):
    """A folder is a store's, or a fresh run's, only if it holds nothing but a lease: a run
    refuses the user's own ``lease/`` files (the lease's release once removed the folder
    whole) before it writes anything there."""
    for extra in ({"notes.txt": "n"}, {}):
        folder = tmp_path / f"project{len(extra)}"
        (folder / "lease").mkdir(parents=True)
        (folder / "lease" / "contract.pdf").write_text("precious")
        for name, text in extra.items():
            (folder / name).write_text(text)
        before = sorted(p.relative_to(folder) for p in folder.rglob("*"))
        code = run_cli("--catalogue", str(catalogue), "--output", str(folder))
        assert code == 2 and "is not empty and holds no run" in capsys.readouterr().err
        assert sorted(p.relative_to(folder) for p in folder.rglob("*")) == before
        assert (folder / "lease" / "contract.pdf").read_text() == "precious"


def test_a_lease_that_another_run_takes_is_lost_and_its_release_leaves_theirs(tmp_path):
    """The keep-alive finds the lease taken: ``check`` raises from then on (the driver stops
    its tasks and the run), and ``release`` leaves the other run's lease in place."""
    from gpnet_datagen.datagen.lease import LeaseHeld
    from gpnet_datagen.storage.layout import LEASE_KEY
    from gpnet_datagen.storage.store import get_bytes, set_bytes

    store = open_store(str(tmp_path / "s.zarr"))
    lease = Lease(store, timeout=0.4)
    lease.acquire(keep_alive=True)
    lease.check()  # held: nothing raised
    other = Lease(store, timeout=0.4, owner="another run")
    set_bytes(store, LEASE_KEY, other._record())  # taken while this run was paused
    deadline = time.monotonic() + 5.0
    with pytest.raises(LeaseHeld, match="lost its lease"):
        while time.monotonic() < deadline:
            lease.check()
            time.sleep(0.05)
    lease.release()
    assert b"another run" in get_bytes(store, LEASE_KEY)


def test_a_lease_is_stale_after_its_holders_timeout_not_the_readers(tmp_path):
    """The record carries its holder's timeout: a lease renewed every 15 s (timeout 60) is
    held for a run whose own timeout is 0.1 s, and one with a 0.2 s timeout is stale once
    that passes, though its holder (this process) is alive, to a run whose timeout is 60 s."""
    from gpnet_datagen.datagen.lease import LeaseHeld

    store = open_store(str(tmp_path / "s.zarr"))
    holder = Lease(store, timeout=60.0)
    holder.acquire()
    time.sleep(0.3)
    with pytest.raises(LeaseHeld, match="expires in (59|60) s"):
        Lease(store, timeout=0.1).refuse_if_held()
    holder.release()
    short = Lease(store, timeout=0.2)
    short.acquire()
    time.sleep(0.3)
    assert Lease(store, timeout=60.0).refuse_if_held()["owner"] == short.owner  # stale: no error


def test_a_task_of_a_run_that_lost_its_lease_writes_nothing(tmp_path):
    """A task carries its driver's lease owner: where another run holds the lease, it
    neither removes the object's committed output nor commits; and a lease taken while it
    writes stops it before its commit (the run that took over writes the object)."""
    from conftest import catalogue_urdf
    from gpnet_datagen.datagen.lease import LeaseHeld, holder_fence
    from gpnet_datagen.datagen.presets import build_config
    from gpnet_datagen.datagen.task import process_object
    from gpnet_datagen.render import iter_views
    from gpnet_datagen.storage.layout import LEASE_KEY
    from gpnet_datagen.storage.store import set_bytes
    from gpnet_datagen.storage.writer import create_store, write_failure, write_object
    from gpnet_datagen.workers import annotate_object

    config = build_config("mini", None)
    folder = tmp_path / "fenced.zarr"
    store = create_store(str(folder), config, 0)
    lease = Lease(open_store(str(folder)))
    lease.acquire()
    bundle = read_bundle(str(catalogue_urdf(1)), "001.urdf")

    def files() -> dict[str, bytes]:
        return {
            str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()
        }

    try:
        commit = process_object(bundle, "001", config, 0, str(folder), lease_owner=lease.owner)
        assert commit.status == "ok"
        before = {k: v for k, v in files().items() if not k.startswith("lease")}
        lost = "a run that lost it"
        with pytest.raises(LeaseHeld, match="no longer holds"):
            process_object(bundle, "001", config, 0, str(folder), lease_owner=lost)
        with pytest.raises(LeaseHeld, match="no longer holds"):
            write_failure(
                store,
                "001",
                "object",
                "unreadable",
                "m",
                source="x",
                fence=holder_fence(store, lost),
            )
        assert {k: v for k, v in files().items() if not k.startswith("lease")} == before
        # the lease taken between the task's first fence and its commit
        other = Lease(open_store(str(folder)), owner="another run")

        def taken(name: str) -> None:
            set_bytes(store, LEASE_KEY, other._record())

        a = config.annotation
        record = annotate_object(str(catalogue_urdf(2)), a, 0, object_id="002")
        views = iter_views(record, config.cameras, config.render, 0, a.table.top_z)
        with pytest.raises(LeaseHeld, match="no longer holds"):
            write_object(store, record, views, taken, holder_fence(store, lease.owner))
        assert not (folder / "commits" / "002").exists()
    finally:
        set_bytes(store, LEASE_KEY, lease._record())
        lease.release()


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("annotation:\n  sampling:\n    target_grasps: many\n", "target_grasps"),
        ("sampling:\n  target_grasps: 3\n", "sampling"),
        ("annotation:\n  sampling:\n    target_grasps: -3\n", "target_grasps"),
        ("annotation:\n  sampling:\n    grasp_cout: 3\n", "grasp_cout"),
        # an unknown key: the closest valid one, and the section's keys
        (
            "annotation:\n  sampling:\n    target_grasp: 3\n",
            "annotation.sampling.target_grasp: unknown key; did you mean `target_grasps`? "
            "(annotation.sampling takes: ",
        ),
        ("cameras:\n  view_per_pose: 3\n", "did you mean `views_per_pose`?"),
        ("camras: {}\n", "camras: unknown key; did you mean `cameras`? (the config takes: "),
        ("annotation:\n  mesh:\n    width_min: 0.2\n", "width_min"),
        ("annotation: [\n", "not valid YAML"),  # a YAMLError is no ValueError: said, no trace
    ],
)
def test_bad_configs_exit_before_ray_naming_the_field(tmp_path, capsys, text, field):
    config = tmp_path / "bad.yaml"
    config.write_text(text)
    assert run_cli("--config", str(config), "--output", str(tmp_path / "x.zarr")) == 2
    assert field in capsys.readouterr().err
    assert not (tmp_path / "x.zarr").exists()


@pytest.mark.parametrize(
    ("args", "said"),
    [
        (["run", "--scenes", "-1"], "invalid value: scenes.count"),
        (["run", "--scenes", "100000000000"], "invalid value: scenes.count"),
        (["annotate", "--config", "missing.yaml"], "cannot read config missing.yaml"),
    ],
)
def test_bad_options_exit_naming_the_option_not_a_file(tmp_path, capsys, args, said):
    """A count past any run's size is refused before the driver holds a list of it."""
    output = [] if args[0] == "annotate" else ["--output", str(tmp_path / "x.zarr")]
    assert main([*args, *output]) == 2
    assert said in capsys.readouterr().err
    assert not (tmp_path / "x.zarr").exists()


@pytest.mark.parametrize(
    "args",
    [
        ["--help"],
        ["run", "--help"],
        ["run", "--preset", "mnii"],
        ["run", "--scenes", "-1", "--output", "x.zarr"],
        ["run", "--config", "bad.yaml", "--output", "x.zarr"],
        ["run", "--seed", "-1", "--output", "x.zarr"],
        ["run", "--max-objects", "0", "--output", "x.zarr"],
        ["run", "--lease-timeout", "0", "--output", "x.zarr"],
        ["annotate", "--config", "bad.yaml"],
        ["evaluate", "--trials", "0"],
        ["evaluate", "--policy", "model"],
        ["evaluate", "--out", "afile"],
        ["evaluate", "--json", "afolder"],
        ["evaluate", "--json", "afile/r.json"],
        ["evaluate", "--json", "missing/r.json"],
        ["evaluate", "--max-objects", "0"],
        ["evaluate", "--max-objects", "-1"],
        ["evaluate", "--support", "shelf"],
        ["evaluate", "--scene-mode", "piled"],
        ["evaluate", "--scenes", "0"],
        ["evaluate", "--workers", "0"],
        ["evaluate", "--seed", "-1"],
        ["evaluate", "--policy", "model", "--checkpoint", "bad.pt"],
        ["run", "--support", "shelf", "--output", "x.zarr"],
        ["run", "--scene-mode", "piled", "--scenes", "0", "--output", "x.zarr"],
        ["run", "--collision-cache", "afile", "--output", "x.zarr"],
        ["run", "--collision-cache", "afile/cache.zarr", "--output", "x.zarr"],
        ["run", "--config", "cache-under-a-file.yaml", "--output", "x.zarr"],
        ["run", "--output", "afile"],
        ["run", "--output", "afile/x.zarr"],
        ["run", "--num-cpus", "0", "--output", "x.zarr"],
        ["annotate", "--output", "afile"],
        ["annotate", "--max-objects", "0"],
        ["audit", "x.zarr", "--out", "afolder"],
        ["audit", "x.zarr", "--collision-cache", "afile/cache.zarr"],
        ["audit", "x.zarr", "--sample", "0"],
        ["report", "x.zarr", "--out", "afile"],
        ["report", "x.zarr", "--out", "afile/page", "--views", "3"],
        ["report", "x.zarr", "--out", "page", "--views", "0"],
        ["bench", "--json", "afolder"],
        ["bench", "--json", "missing/bench.json"],
        ["bench", "--objects", "0"],
        ["bench", "--scenes", "-1"],
    ],
)
def test_help_and_argument_errors_are_answered_before_ray_and_the_geometry_stack(tmp_path, args):
    """The usage, and every error in the arguments or the config, comes before Ray, trimesh,
    pybullet or embree is imported (they take seconds to import on a laptop), in one line:
    an output's place (a file where a folder or a store is meant, a folder where a file is,
    a folder that does not exist), a count below 1, a scene option without scenes, a
    collision cache under a file, a checkpoint that is not one."""
    (tmp_path / "bad.yaml").write_text("camras: {}\n")
    (tmp_path / "afile").write_text("a file\n")
    (tmp_path / "afolder").mkdir()
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    (tmp_path / "cache-under-a-file.yaml").write_text(
        "storage: {collision_cache: afile/cache.zarr}\n"
    )
    code = (
        "import sys\n"
        "from gpnet_datagen.datagen.cli import main\n"
        "try:\n"
        f"    status = main({args!r})\n"
        "except SystemExit as exit:\n"
        "    status = exit.code\n"
        "heavy = ('ray', 'trimesh', 'pybullet', 'embreex', 'coacd', 'fcl')\n"
        "print('status', status, [m for m in heavy if m in sys.modules])\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60
    )
    said = done.stdout.strip().splitlines()[-1]
    assert said.endswith("[]"), said
    assert said.startswith("status 0" if "--help" in args else "status 2"), said
    assert not (tmp_path / "x.zarr").exists()
    if "--help" not in args and "--preset" not in args:  # argparse's own: usage, then error
        assert len(done.stderr.strip().splitlines()) == 1, done.stderr
        assert "Traceback" not in done.stderr


def test_a_catalogue_folder_without_meshes_and_a_damaged_manifest_are_said(tmp_path, capsys):
    """An empty folder is refused as a glob that matches nothing is (not an empty store and
    exit 0); a store whose root zarr.json is not JSON is named as damaged."""
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "README.txt").write_text("meshes go here")
    code = run_cli("--catalogue", str(tmp_path / "empty"), "--output", str(tmp_path / "x.zarr"))
    assert code == 2 and "holds no mesh or URDF (1 other files)" in capsys.readouterr().err
    assert not (tmp_path / "x.zarr").exists()
    damaged = tmp_path / "damaged.zarr"
    damaged.mkdir()
    (damaged / "zarr.json").write_text("{not json")
    assert run_cli("--output", str(damaged), "--resume") == 2
    assert "zarr.json is damaged" in capsys.readouterr().err


def test_a_urdf_naming_a_file_of_another_type_is_refused_without_reading_it(tmp_path):
    """The mesh a URDF names is refused by its name before it is read: /dev/zero would be
    read without end."""
    from gpnet_datagen.workers.mesh.mesh_io import parse_bundle, read_bundle

    urdf = tmp_path / "zero.urdf"
    mesh = '<geometry><mesh filename="/dev/zero"/></geometry>'
    urdf.write_text(
        f'<robot name="z"><link name="l"><visual>{mesh}</visual>'
        f"<collision>{mesh}</collision></link></robot>"
    )
    bundle = read_bundle(str(urdf), str(urdf))
    assert bundle.mesh is None
    with pytest.raises(MeshError) as refused:
        parse_bundle(bundle, "z")
    assert refused.value.reason == "unsupported_format"


def test_an_output_that_is_a_file_is_refused(tmp_path, capsys):
    target = tmp_path / "file.zarr"
    target.write_text("not a store")
    assert run_cli("--output", str(target), "--max-objects", "1") == 2
    assert "is a file" in capsys.readouterr().err


def test_info_json_is_machine_readable(mini, capsys):
    url = mini[0]
    assert main(["info", url, "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["objects_failed"] == 1 and info["failures"][0]["object"] == "168"
    assert info["views"] == sum(c.views for c in open_dataset(url).objects) > 0
