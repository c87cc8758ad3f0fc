"""``datagen export --format gpnet`` (SPEC §14): the authors' training layout, rebuilt into
their training target from the exported files alone and compared with our dense targets."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from conftest import small_config, write_small_store
from gpnet_datagen.datagen.cli import main
from gpnet_datagen.datagen.export import COLUMNS, hinge_ranges, run_lengths
from gpnet_datagen.storage.loaders.targets import dense_targets
from gpnet_datagen.storage.reader import open_dataset


def y_true_of(root: Path, i: int, threshold: float = 0.5) -> np.ndarray:
    """The authors' 8-channel target of view ``i`` made from the exported files, as
    AuCoRoboticsMU/GP-net src/data.py makes it (contact representation, no crop): channel 0
    has-label (every off-object pixel and every row's pixel), 1 the label (ε x collision-free
    >= threshold), 2-5 the quaternion, 6 the width."""
    tensors = root / "tensors"
    segmask = np.load(tensors / f"binary_{i:07d}.npz")["arr_0"].squeeze()
    rows = np.load(tensors / f"contact_grasps_{i:07d}.npz")["arr_0"]
    y = np.zeros((*segmask.shape, 8))
    y[segmask == 0, 0] = 1
    if rows.size == 0:
        return y
    u, v = rows[:, 3].astype(int), rows[:, 4].astype(int)
    labels = np.where(rows[:, 11] * rows[:, 12] >= threshold, 1, 0)
    y[v, u, 0] = 1
    y[v, u, 1] = labels
    y[v, u, 2:6] = rows[:, 6:10]
    y[v, u, 6] = rows[:, 5]
    return y


def tensor_list(root: Path) -> np.ndarray:
    """The view numbers the authors' ``get_tensor_list`` (src/utils.py) gives."""
    names = os.listdir(root / "tensors")
    pointers = sorted(name.split("_")[-1][:-4] for name in names if "labels" in name)
    return np.arange(0, int(pointers[-1]) + 1)


def assert_targets_agree(url: str, out: Path) -> int:
    """Every view's rebuilt target equals our dense targets at every pixel with a label;
    returns the number of label-row pixels compared."""
    ds = open_dataset(url)
    assert len(tensor_list(out)) == len(ds)
    compared = 0
    for i in range(len(ds)):
        ours = dense_targets(ds[i])
        theirs = y_true_of(out, i)
        assert np.array_equal(theirs[..., 0] == 1, ours["has_label"])
        at = ours["has_label"]
        assert np.array_equal(theirs[at, 1], ours["q"][at])
        np.testing.assert_array_equal(theirs[at, 6].astype(np.float32), ours["width"][at])
        rows = ds[i].labels["uv"]
        mine = theirs[rows[:, 1], rows[:, 0], 2:6]
        dots = np.abs(np.sum(mine * ours["quaternion"][rows[:, 1], rows[:, 0]], axis=1))
        assert np.all(dots >= 1 - 1e-6)  # the same rotation (q and -q alike)
        compared += len(rows)
    return compared


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> str:
    url = str(tmp_path_factory.mktemp("export-store") / "s.zarr")
    write_small_store(url, (0, 3))
    return url


@pytest.fixture(scope="module")
def scene_store(tmp_path_factory) -> str:
    """Three objects and one arranged clutter scene of them, written as a run writes it."""
    from gpnet_datagen.render.views import render_scene_views
    from gpnet_datagen.storage.records import object_record
    from gpnet_datagen.storage.writer import write_scene
    from gpnet_datagen.workers.scenes.clutter_scene import AnnotatedObjects, build_scene

    url = str(tmp_path_factory.mktemp("export-scene") / "s.zarr")
    config = small_config()
    config = config.model_copy(
        update={"scenes": config.scenes.model_copy(update={"mode": "arranged", "count": 1})}
    )
    store = write_small_store(url, (0, 1, 3), config=config)
    ds = open_dataset(url)
    objects = AnnotatedObjects(lambda oid: object_record(ds.object_group(oid)))
    ids = [c.id for c in ds.objects]
    scene, records = build_scene("scene-000000", ids, objects, config, 0)
    views = render_scene_views(
        scene, records, config.cameras, config.scenes, config.render, 0, config.furniture
    )
    write_scene(store, scene, views)
    return url


def test_an_export_rebuilds_our_targets_as_the_authors_data_py_does(store, tmp_path, capsys):
    from gpnet_datagen.storage.checks.data_digest import data_digest

    before = data_digest(store)
    out = tmp_path / "gpnet"
    assert main(["export", store, str(out), "--quiet", "--val-fraction", "0.5"]) == 0
    assert "exported" in capsys.readouterr().out
    assert assert_targets_agree(store, out) > 50
    assert data_digest(store) == before  # the export only reads
    meta = json.loads((out / "export.json").read_text())
    assert meta["data_sha256"] == before and meta["columns"] == list(COLUMNS)
    assert meta["config_digest"] == open_dataset(store).manifest.config_digest
    assert meta["options"] == {"format": "gpnet", "depth": "clean", "val_fraction": 0.5, "seed": 0}
    assert any("7a" in line for line in meta["differences"])
    # the split: whole objects to one side, every view once, as their train.py reads it
    train = np.loadtxt(out / "train_indices.txt", dtype=int, ndmin=1)
    val = np.loadtxt(out / "val_indices.txt", dtype=int, ndmin=1)
    assert sorted([*train, *val]) == list(range(meta["views"]))
    objects = {int(np.load(out / "tensors" / f"labels_{i:07d}.npy")[1]) for i in val}
    assert objects and objects.isdisjoint(
        int(np.load(out / "tensors" / f"labels_{i:07d}.npy")[1]) for i in train
    )
    # the rows: float32, 13 columns, the depth the store holds, the centre at the row's TCP
    ds = open_dataset(store)
    rows = np.load(out / "tensors" / "contact_grasps_0000000.npz")["arr_0"]
    assert rows.dtype == np.float32 and rows.shape == (len(ds[0].labels["q"]), 13)
    np.testing.assert_array_equal(rows[:, 2], ds[0].labels["tcp_depth"])
    depth = np.load(out / "tensors" / "depth_im_0000000.npz")["arr_0"]
    assert depth.dtype == np.float32 and np.array_equal(depth, ds[0].depth)
    # hinge: -1 exactly where no orientation is free, else whole half-regions of 15°
    hinge = rows[:, 10]
    assert np.array_equal(hinge == -1, rows[:, 12] == 0)
    steps = hinge[hinge >= 0] / np.radians(15.0)
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-4)
    # centre rows: one per centre pixel, every contact row's grasp among them where it wins
    centres = np.load(out / "tensors" / "centre_grasps_0000000.npz")["arr_0"]
    keys = centres[:, 1].astype(int) * 640 + centres[:, 0].astype(int)
    assert len(np.unique(keys)) == len(keys) and len(centres) >= 1


def test_a_clutter_scene_exports_to_the_same_targets(scene_store, tmp_path):
    out = tmp_path / "gpnet"
    assert main(["export", scene_store, str(out), "--quiet", "--val-fraction", "0.34"]) == 0
    ds = open_dataset(scene_store)
    assert len(ds.scenes) == 1 and len(ds) > ds.object_view_count
    assert assert_targets_agree(scene_store, out) > 0
    first = ds.object_view_count
    assert np.load(out / "tensors" / f"labels_{first:07d}.npy")[2] == ds.scenes[0].id
    binary = np.load(out / "tensors" / f"binary_{first:07d}.npz")["arr_0"]
    assert set(np.unique(binary)) <= {0, 255} and np.array_equal(binary > 0, ds[first].mask)


def test_noisy_depth_is_the_stores_kinect_model_seeded(store, tmp_path):
    from gpnet_datagen.storage.loaders.transforms import kinect_noise

    out = tmp_path / "noisy"
    assert main(["export", store, str(out), "-q", "--depth", "noisy", "--seed", "3"]) == 0
    depth = np.load(out / "tensors" / "depth_im_0000001.npz")["arr_0"]
    expected = kinect_noise(open_dataset(store)[1].depth, np.random.default_rng([3, 1]))
    assert np.array_equal(depth, expected)
    assert not np.array_equal(depth, open_dataset(store)[1].depth)


def test_refusals_exit_2_and_leave_out_as_it_was(store, tmp_path, capsys):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "mine.txt").write_text("keep me")
    assert main(["export", store, str(out), "-q"]) == 2
    assert "not empty" in capsys.readouterr().err
    assert (out / "mine.txt").read_text() == "keep me"
    assert main(["export", str(tmp_path / "nothing.zarr"), str(tmp_path / "o"), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a gpnet-datagen store" in err[0]
    assert main(["export", store, str(tmp_path / "o"), "--val-fraction", "1"]) == 2
    assert "--val-fraction" in capsys.readouterr().err
    (tmp_path / "a-file").write_text("")
    assert main(["export", store, str(tmp_path / "a-file"), "-q"]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err
    assert main(["export", store, str(tmp_path / "o"), "--seed", "-1"]) == 2
    assert "--seed must be >= 0" in capsys.readouterr().err
    assert main(["export", store, str(out), "-q", "--overwrite"]) == 0
    assert not (out / "mine.txt").exists() and (out / "export.json").exists()
    assert not [p for p in tmp_path.iterdir() if ".export-" in p.name]


def test_argument_errors_import_nothing_heavy(tmp_path):
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from gpnet_datagen.datagen.cli import main\n"
        "status = main(['export', 'x.zarr', 'o', '--val-fraction', '-1'])\n"
        "heavy = ('ray', 'trimesh', 'pybullet', 'embreex', 'coacd', 'fcl', 'zarr', 'torch')\n"
        "print('status', status, [m for m in heavy if m in sys.modules])\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60
    )
    assert done.stdout.strip().splitlines()[-1] == "status 2 []"


def test_hinge_ranges_are_the_authors_half_regions():
    """Analytic: a grasp along +y (reference approach -z) free at orientations 2..6 (5 free,
    median 4) has the range 2 x 15°; free everywhere, 12 x 15° (π); free nowhere, -1. A run
    that wraps past 360° is one region."""
    free = np.zeros((4, 24), bool)
    free[0, 2:7] = True
    free[1] = True
    free[3, [22, 23, 0, 1]] = True
    np.testing.assert_array_equal(run_lengths(free)[3, [22, 23, 0, 1, 2]], [4, 4, 4, 4, 0])
    axes = np.tile([0.0, 1.0, 0.0], (4, 1))
    theta = np.radians([4 * 15.0, 0.0, 0.0, 0.0 - 7.5])  # region 3's median: half-way 23, 0
    from gpnet_datagen.workers.grasps.hinge import approach_directions

    approach = np.stack(
        [approach_directions(axes[i : i + 1], theta[i : i + 1])[0, 0] for i in range(4)]
    )
    out = hinge_ranges(free, axes, approach, 15.0)
    np.testing.assert_allclose(out, [np.pi / 6, np.pi, -1.0, np.pi / 6], atol=1e-6)


def test_centre_rows_are_grasps_with_both_contacts_in_the_image(store, tmp_path):
    """A centre row that carries a contact is that contact's stored row, and its grasp has
    both contacts in the image (the authors' rule); one row per centre pixel."""
    from gpnet_datagen.render.cameras import project
    from gpnet_datagen.storage.records import object_record, scene_records

    out = tmp_path / "gpnet"
    assert main(["export", store, str(out), "-q"]) == 0
    ds = open_dataset(store)
    checked = 0
    for i in range(len(ds)):
        sample = ds[i]
        (oid,) = sample.object_ids
        grasps = object_record(ds.object_group(oid)).grasps
        scene = {r.scene_id: r for r in scene_records(ds.scene_group(oid))}[sample.scene_id]
        T = np.linalg.inv(sample.T_world_camera) @ scene.T_world_object[0]
        centres = np.load(out / "tensors" / f"centre_grasps_{i:07d}.npz")["arr_0"]
        keys = centres[:, 1].astype(int) * 640 + centres[:, 0].astype(int)
        assert len(np.unique(keys)) == len(keys)
        labels = sample.labels
        row_of = {
            (int(u), int(v)): g for (u, v), g in zip(labels["uv"], labels["grasp_id"], strict=True)
        }
        for row in centres[~np.isnan(centres[:, 3])]:
            g = row_of[(int(row[3]), int(row[4]))]
            contacts = grasps.contacts[g] @ T[:3, :3].T + T[:3, 3]
            uv = np.round(project(contacts, sample.intrinsics))
            assert np.all((uv >= 0) & (uv < [640, 480])), (i, g, uv)
            checked += 1
    assert checked > 50
