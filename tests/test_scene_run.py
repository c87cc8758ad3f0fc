"""Scene runs (SPEC §9) on a real local Ray: objects first, then scenes read from the store;
the same bytes with 1 and 2 workers, a killed worker or driver costing only time."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pytest

from conftest import CATALOGUE, driver_command, kill_driver_after
from gpnet_datagen.datagen.cli import main
from gpnet_datagen.storage.checks.validate import validate_store
from gpnet_datagen.storage.info import store_info
from gpnet_datagen.storage.reader import open_dataset
from gpnet_datagen.storage.store import read

SCENES = 4


@pytest.fixture(scope="module")
def catalogue(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("scene-catalogue")
    for name in ("000", "001", "003"):
        shutil.copytree(CATALOGUE / name, folder / name)
    return folder


def run_cli(cpus: int, *args: str) -> int:
    return main(["run", "--num-cpus", str(cpus), "--quiet", "--scenes", str(SCENES), *args])


@pytest.fixture(scope="module")
def reference(catalogue, tmp_path_factory) -> str:
    """A mini scene run on one worker, undisturbed."""
    url = str(tmp_path_factory.mktemp("scene-reference") / "reference.zarr")
    assert run_cli(1, "--catalogue", str(catalogue), "--output", url) == 0
    return url


def edit_packed(url: Path, group: str, name: str, edit) -> None:
    """Apply ``edit`` (in place) to the packed member ``name`` of the group at ``group``,
    with zarr and numpy only: the member is a view into the group's packed bytes."""
    import zarr

    entry = zarr.open_group(str(url), path=group, mode="r").attrs["packed"][name]
    packed = zarr.open_array(str(url), path=f"{group}/packed", mode="r+")
    raw = packed[...]
    size = int(np.prod(entry["shape"])) * np.dtype(entry["dtype"]).itemsize
    piece = raw[entry["offset"] : entry["offset"] + size].view(entry["dtype"])
    edit(piece.reshape(entry["shape"]))
    packed[...] = raw


def store_files(url: str) -> dict[str, bytes]:
    """Every file of a local store but the driver's lease, by relative path."""
    root = Path(url)
    return {
        str(p.relative_to(root)): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and not str(p.relative_to(root)).startswith("lease")
    }


def test_a_scene_run_validates_and_counts_its_scenes(reference, capsys):
    assert validate_store(reference) == []
    assert main(["info", reference]) == 0
    assert "scene_views" in capsys.readouterr().out
    info = store_info(reference)
    assert info["objects_ok"] == 3 and info["scenes"] + info["scenes_failed"] == SCENES
    assert info["scenes"] >= 1 and info["scene_views"] == 5 * info["scenes"]
    ds = open_dataset(reference)
    assert len(ds) == ds.object_view_count + info["scene_views"]
    sample = ds[len(ds) - 1]
    # a clutter view names its scene, and no object (it shows several)
    assert sample.object_id is None and sample.scene_id.startswith("scene-")
    k = sample.labels["object_index"]
    u, v = sample.labels["uv"][:, 0], sample.labels["uv"][:, 1]
    assert len(k) and np.array_equal(sample.instance[v, u], k)
    assert set(np.unique(sample.instance)) <= set(range(len(sample.object_ids) + 1))
    assert np.array_equal(sample.mask, sample.instance > 0)
    # a lone object's view is the smallest scene: the same fields, one object
    first = ds[0]
    assert first.object_ids == (first.object_id,) and first.object_id is not None
    assert first.scene_id == f"{first.object_id}.pose-{first.pose_index}"
    assert set(np.unique(first.labels["object_index"])) <= {1}


def test_a_clutter_scene_is_ten_keys_and_an_object_thirteen(reference):
    """Schema 6 on a real run: a clutter scene is its scene group's 9 keys (its zarr.json; a
    zarr.json and one chunk or shard each of packed, images, label_ints and label_floats)
    and its commit; an object the same and its annotation's 3 (13), whatever its views;
    ``storage.info.task_keys`` (``benchmarks/store_keys.py``) counts the same."""
    from gpnet_datagen.storage.info import task_keys

    root = Path(reference)
    group = {"zarr.json", "packed/zarr.json", "packed/c/0", "images/zarr.json"}
    group |= {"images/c/0/0/0/0", "label_ints/zarr.json", "label_ints/c/0/0"}
    group |= {"label_floats/zarr.json", "label_floats/c/0/0"}
    ds = open_dataset(reference)
    assert ds.scenes and ds.objects
    for commit in ds.scenes + ds.objects:
        scene = root / "scenes" / commit.id
        files = {p.relative_to(scene).as_posix() for p in scene.rglob("*") if p.is_file()}
        assert files == group
        assert [p.name for p in (root / "commits" / commit.id).rglob("*")] == ["zarr.json"]
        if commit.kind == "object":
            annotation = root / "objects" / commit.id
            found = {p.relative_to(annotation).as_posix() for p in annotation.rglob("*")}
            assert {f for f in found if (annotation / f).is_file()} == {
                "zarr.json",
                "packed/zarr.json",
                "packed/c/0",
            }
    keys = task_keys(reference)
    assert (keys["scene"]["keys_min"], keys["scene"]["keys_max"]) == (10, 10)
    assert (keys["object"]["keys_min"], keys["object"]["keys_max"]) == (13, 13)
    assert keys["scene"]["tasks"] == len(ds.scenes) and keys["object"]["tasks"] == len(ds.objects)


def test_two_workers_and_a_killed_scene_worker_give_the_same_bytes(
    catalogue, reference, tmp_path, monkeypatch, capsys
):
    marker = tmp_path / "died"
    monkeypatch.setenv("DATAGEN_FAULT", f"scene-000001:writing:{marker}")
    url = str(tmp_path / "two.zarr")
    assert run_cli(2, "--catalogue", str(catalogue), "--output", url) == 0
    assert marker.exists()  # the scene's worker did die once, half-way through its arrays
    out = capsys.readouterr().out
    assert "scenes retried because a node died: 0, a worker died: 1," in out
    assert "(scene-000001)" in out
    a, b = store_files(url), store_files(reference)
    assert a.keys() == b.keys()
    assert [k for k in a if a[k] != b[k]] == []


def test_a_killed_driver_resumes_the_scenes_it_had_not_committed(catalogue, reference, tmp_path):
    url = str(tmp_path / "killed.zarr")
    command = [*driver_command(catalogue, url), "--scenes", str(SCENES)]
    committed = kill_driver_after(command, Path(url) / "commits", 1, 180, "scene-*")
    assert 1 <= committed < SCENES
    from gpnet_datagen.datagen.catalogue import object_ids, resolve_catalogue
    from gpnet_datagen.datagen.driver import run
    from gpnet_datagen.datagen.presets import build_config

    config = build_config("mini", None)
    config = config.model_copy(
        update={"scenes": config.scenes.model_copy(update={"count": SCENES})}
    )
    sources = resolve_catalogue(str(catalogue)).entries
    summary = run(
        sources, object_ids(sources), config, 0, url, resume=True, num_cpus=2, progress=False
    )
    assert summary.objects.skipped == 3 and summary.scenes.skipped == committed
    assert summary.scenes.ok + summary.scenes.failed == SCENES - committed
    a, b = store_files(url), store_files(reference)
    assert a.keys() == b.keys() and [k for k in a if a[k] != b[k]] == []


def test_scene_views_load_through_the_torch_adapter(reference):
    torch = pytest.importorskip("torch", reason="the optional torch extra")
    from gpnet_datagen.storage.loaders.torch_adapter import torch_views

    ds = open_dataset(reference)
    scene_views = np.arange(ds.object_view_count, len(ds))
    loader = torch.utils.data.DataLoader(
        torch_views(reference, indices=scene_views), batch_size=2, num_workers=2
    )
    batch = next(iter(loader))
    assert batch["instance"].shape == (2, 480, 640) and batch["instance"].max() >= 1
    # dense targets: every non-object pixel is a negative with a loss, as for an object
    off = batch["instance"] == 0
    assert batch["has_label"][off].all() and (batch["q"][off] == 0).all()


def halved(sample):
    """A view at half size (every other pixel), its rows moved to the pixel they fall in: rows
    come to share pixels, as a user's downscaling transform makes them."""
    labels = dict(sample.labels, uv=sample.labels["uv"] // 2)
    return dataclasses.replace(
        sample,
        depth=sample.depth[::2, ::2].copy(),
        mask=sample.mask[::2, ::2].copy(),
        instance=sample.instance[::2, ::2].copy(),
        labels=labels,
    )


def in_steps(sample):
    """The view with its depth in uint16 0.1 mm steps."""
    return dataclasses.replace(sample, depth=np.round(sample.depth * 1e4).astype(np.uint16))


def test_the_torch_loader_gives_a_dataloaders_batches_of_torch_views(reference):
    torch = pytest.importorskip("torch", reason="the optional torch extra")
    from gpnet_datagen.storage.loaders.torch_adapter import torch_loader, torch_views

    ds = open_dataset(reference)
    picked = np.r_[0 : ds.object_view_count : 4, ds.object_view_count : len(ds) : 2]
    shared = [
        len(uv) - len(np.unique(uv, axis=0))
        for uv in (halved(ds[int(i)]).labels["uv"] for i in picked)
    ]
    assert sum(shared) > 0  # the halved views' rows share pixels: the later row wins there
    # spawned workers (macOS's default) find both datasets' classes by name when unpickling
    runs = [(None, {"num_workers": 2}, None), (halved, {}, None), (None, {}, "cpu")]
    runs.append((in_steps, {}, None))  # a transform's own uint16 array keeps its dtype
    runs.append((halved, {"num_workers": 1, "multiprocessing_context": "spawn"}, None))
    for transform, workers, device in runs:
        options = {"batch_size": 3, "shuffle": True, **workers}
        theirs = torch.utils.data.DataLoader(
            torch_views(reference, picked, transform),
            generator=torch.Generator().manual_seed(5),
            **options,
        )
        ours = torch_loader(
            reference,
            picked,
            transform,
            device=device,
            generator=torch.Generator().manual_seed(5),
            **options,
        )
        assert len(ours) == len(theirs)
        count, instances = 0, 0
        for a, b in zip(theirs, ours, strict=True):
            assert list(a) == list(b)
            for name in a:
                assert a[name].dtype == b[name].dtype and a[name].shape == b[name].shape, name
                assert torch.equal(a[name], b[name]), name
            count, instances = count + len(b["depth"]), max(instances, int(b["instance"].max()))
        assert count == len(picked) and instances >= 2  # scene views came through
    with pytest.raises(TypeError, match="collate_fn"):
        torch_loader(reference, collate_fn=list)
    with pytest.raises(TypeError, match="batch_size"):
        torch_loader(reference, batch_size=None)


def test_audit_lifts_scene_rows_with_their_neighbours(reference):
    from gpnet_datagen.datagen.inspection.audit import run_audit, sample_rows

    ds = open_dataset(reference)
    chosen = sample_rows(ds, 400, seed=0)
    groups = len(ds.objects) + len(ds.scenes)
    assert any(g >= len(ds.objects) for g, *_ in chosen) and all(g < groups for g, *_ in chosen)
    report = run_audit(reference, 12, seed=2)
    assert len(report.trials) == 12 and any(t.scene_id for t in report.trials)
    scenes = {c.id: c for c in ds.scenes}
    for trial in report.trials:
        if trial.scene_id is not None:
            objects = scenes[trial.scene_id].object_ids
            assert objects[trial.object_index - 1] == trial.object_id
            sample = ds[ds.scene_views(trial.scene_id)[trial.view]]
            assert sample.labels["grasp_id"][trial.row] == trial.grasp_id
            assert sample.labels["object_index"][trial.row] == trial.object_index
    assert set(report.collision_models) <= {c.id for c in ds.objects}


def test_report_shows_scene_tiles_with_instance_outlines(reference, tmp_path):
    import cv2

    from gpnet_datagen.datagen.inspection.overlay import OUTLINE, draw_view
    from gpnet_datagen.datagen.inspection.report import write_report

    page = write_report(reference, tmp_path / "report", views=4)
    html = page.read_text()
    assert "Sample scene views" in html and "scenes composed" in html
    assert cv2.imread(str(tmp_path / "report" / "scenes.png")) is not None
    # every instance is outlined on its own: the outline runs along each object's boundary
    ds = open_dataset(reference)
    sample = ds[len(ds) - 1]
    image = draw_view(sample)
    for k in np.unique(sample.instance[sample.instance > 0]):
        region = (sample.instance == k).astype(np.uint8)
        edge = region - cv2.erode(region, np.ones((3, 3), np.uint8))
        drawn = np.all(image == OUTLINE, axis=-1)
        assert drawn[edge > 0].mean() > 0.5


def test_scenes_on_furniture_units_end_to_end(catalogue, tmp_path):
    from gpnet_datagen.datagen.inspection.audit import run_audit

    urls = [str(tmp_path / f"units-{cpus}.zarr") for cpus in (2, 1)]
    for cpus, url in zip((2, 1), urls, strict=True):
        assert (
            main(
                [
                    "run",
                    "--num-cpus",
                    str(cpus),
                    "--quiet",
                    "--scenes",
                    "3",
                    "--support",
                    "mixed",
                    "--catalogue",
                    str(catalogue),
                    "--output",
                    url,
                ]
            )
            == 0
        )
    a, b = store_files(urls[0]), store_files(urls[1])
    assert a.keys() == b.keys() and [k for k in a if a[k] != b[k]] == []
    assert validate_store(urls[0]) == []
    info = store_info(urls[0])
    assert info["scenes"] >= 1 and "table" not in info["scene_supports"]
    ds = open_dataset(urls[0])
    for commit in ds.scenes:
        group = ds.scene_group(commit.id)
        boxes = read(group, "support/boxes")
        assert len(boxes) >= 1
        sample = ds[ds.scene_views(commit.id).start]
        # the unit shows in the depth but is no object: instance 0, no rows
        camera = sample.T_world_camera[:3, 3]
        assert 1.0 <= camera[2] <= 1.5 and not np.any(
            np.all((camera >= boxes[:, 0]) & (camera <= boxes[:, 1]), axis=1)
        )
        unit_pixels = (sample.depth > 0) & (sample.instance == 0)
        assert unit_pixels.any()
        u, v = sample.labels["uv"][:, 0], sample.labels["uv"][:, 1]
        assert np.all(sample.instance[v, u] > 0)
    report = run_audit(urls[0], 9, seed=0)
    assert any(t.scene_id for t in report.trials)


def test_a_worker_keeps_the_objects_it_read_for_its_next_scenes(reference, tmp_path):
    """One worker process composes every scene, newest first, sharing the objects it read
    (each read once): the scenes' bytes are the reference's all the same. A store made anew
    at the same place for another run is never served the kept objects."""
    from gpnet_datagen.datagen import task
    from gpnet_datagen.storage.reader import read_commits
    from gpnet_datagen.storage.store import open_store
    from gpnet_datagen.storage.writer import create_store, read_manifest

    copy = tmp_path / "copy.zarr"
    shutil.copytree(reference, copy)
    done = sorted(c.id for c in read_commits(open_store(reference)) if c.kind == "scene")
    for sid in done:  # the clutter scenes go; the objects' tasks stay
        for folder in ("scenes", "commits"):
            shutil.rmtree(copy / folder / sid)
    store = open_store(str(copy))
    manifest = read_manifest(store)
    ids = sorted(c.id for c in read_commits(store) if c.status == "ok")
    for sid in reversed(done):
        task.process_scene(sid, ids, manifest.config, manifest.seed, str(copy))
    kept = task._annotated_objects(store, str(copy))
    assert set(kept._kept) <= set(ids) and len(kept._kept) >= 2  # read once, kept
    assert store_files(str(copy)) == store_files(reference)

    shutil.rmtree(copy)
    create_store(str(copy), manifest.config, manifest.seed + 1)
    assert task._annotated_objects(open_store(str(copy)), str(copy)) is not kept


def test_the_scene_phase_has_its_progress_bar_and_the_rate_counts_its_views(
    reference, catalogue, tmp_path, capsys
):
    """After the objects' bar reached 100 % the scenes ran with nothing on screen, and the
    summary divided the objects' views alone by the whole run's time."""
    url = tmp_path / "resumed.zarr"
    shutil.copytree(reference, url)
    for sid in ("scene-000002", "scene-000003"):
        shutil.rmtree(url / "commits" / sid)
    capsys.readouterr()
    args = ["run", "--num-cpus", "1", "--scenes", str(SCENES), "--catalogue", str(catalogue)]
    assert main([*args, "--output", str(url), "--resume"]) == 0
    out, err = capsys.readouterr()
    assert "2/2" in err and "scene" in err, err  # tqdm's bar for the two scenes left
    line = next(line for line in out.splitlines() if line.startswith("views per second"))
    assert "(objects and scenes)" in line
    seconds = float(next(x for x in out.splitlines() if x.startswith("seconds")).split()[-1])
    views = sum(
        int(x.split()[-1].replace(",", ""))
        for x in out.splitlines()
        if x.startswith(("views ", "scene views")) and not x.startswith("views per")
    )
    # both printed to 0.1: the rate lies within what the rounded seconds and its own rounding allow
    rate = float(line.split()[-1])
    assert views > 0 and views / (seconds + 0.05) - 0.05 <= rate <= views / (seconds - 0.05) + 0.05


def test_validate_finds_a_scene_object_sunk_into_its_support(reference, tmp_path):
    """SPEC §11: a body smaller than its object lets the mesh sink into the table; validate
    checks every clutter scene's meshes against the support (1 mm of contact slop)."""
    from gpnet_datagen.storage.reader import open_dataset

    url = tmp_path / "sunk.zarr"
    shutil.copytree(reference, url)
    sid = open_dataset(url).scenes[0].id

    def sink(poses: np.ndarray) -> None:
        poses[0, 2, 3] -= 0.005  # 5 mm down, into the table

    edit_packed(url, f"scenes/{sid}", "scene/T_world_object", sink)
    sunk = [p for p in validate_store(url) if "into the support" in p.message]
    assert len(sunk) == 1 and sunk[0].group_id == sid
    assert "mm into the support (more than 1 mm)" in sunk[0].message


def test_validate_ties_a_clutter_commit_to_its_scene_and_each_view_to_its_scene_pose(
    reference, tmp_path
):
    """The commit's object ids decide the splits, so they must be the scene's; a view's pose
    is its scene's (an object's scene s is its pose s, a clutter scene's views pose 0)."""
    import json

    from gpnet_datagen.storage.reader import open_dataset

    url = tmp_path / "tied.zarr"
    shutil.copytree(reference, url)
    ds = open_dataset(url)
    sid, oid = ds.scenes[0].id, ds.objects[0].id
    meta = url / "commits" / sid / "zarr.json"
    document = json.loads(meta.read_text())
    document["attributes"]["commit"]["object_ids"] = [oid] * 7
    meta.write_text(json.dumps(document))

    def shift(poses: np.ndarray) -> None:
        poses[0] += 1

    edit_packed(url, f"scenes/{oid}", "views/pose_index", shift)
    problems = validate_store(url)
    assert any(p.group_id == sid and "differ from its commit" in p.message for p in problems)
    assert any(
        p.group_id == oid and p.view == 0 and "is not that of its scene" in p.message
        for p in problems
    )


def test_the_pose_shift_benchmark_reads_the_packed_poses_and_measures_a_move(reference, tmp_path):
    """benchmarks/scene_pose_shift.py reads schema 5's packed scene poses: one object moved
    by 5 mm is the only shift it reports."""
    import json
    import subprocess
    import sys

    url = tmp_path / "moved.zarr"
    shutil.copytree(reference, url)
    sid = open_dataset(url).scenes[0].id

    def move(poses: np.ndarray) -> None:
        poses[0, 0, 3] += 0.005

    edit_packed(url, f"scenes/{sid}", "scene/T_world_object", move)
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "scene_pose_shift.py"
    out = tmp_path / "shift.json"
    done = subprocess.run(
        [sys.executable, str(script), reference, str(url), "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    figures = json.loads(out.read_text())
    placed = sum(len(s.object_ids) for s in open_dataset(reference).scenes)
    assert figures["scenes"] == SCENES and figures["scenes_drawn_otherwise"] == 0
    assert figures["objects_compared"] == placed
    assert figures["moved_mm"]["max"] == pytest.approx(5.0, abs=1e-6)
    assert figures["moved_mm"]["median"] == 0.0
    assert figures["turned_deg"]["max"] == pytest.approx(0.0, abs=1e-4)  # arccos near 1
