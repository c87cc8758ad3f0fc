"""``datagen audit``: stratified rows of a real store replayed as lift tests."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import small_config, write_small_store
from gpnet_datagen.datagen.cli import main
from gpnet_datagen.datagen.inspection.audit import (
    row_grasp,
    run_audit,
    sample_rows,
    wilson_interval,
)
from gpnet_datagen.schemas.audit import STRATA, AuditReport
from gpnet_datagen.storage.reader import open_dataset
from gpnet_datagen.storage.records import object_record
from gpnet_datagen.storage.writer import create_store, write_failure
from gpnet_datagen.workers.grasps.hinge import approach_directions, reference_approach

CONFIG = small_config()


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> str:
    url = str(tmp_path_factory.mktemp("audit") / "run.zarr")
    write_small_store(url, (3, 8))
    return url


@pytest.mark.parametrize(
    ("successes", "trials", "low", "high"),
    [
        (8, 10, 0.4902, 0.9433),
        (0, 10, 0.0, 0.2775),
        (10, 10, 0.7225, 1.0),
        (50, 100, 0.4038, 0.5962),
    ],
)
def test_wilson_interval(successes, trials, low, high):
    assert wilson_interval(successes, trials) == pytest.approx((low, high), abs=1e-4)


def test_rows_are_sampled_per_stratum(store):
    ds = open_dataset(store)
    chosen = sample_rows(ds, 12, seed=3)
    assert len(chosen) == 12
    counts = np.bincount([s for *_, s in chosen], minlength=3)
    assert counts.tolist() == [4, 4, 4]
    for obj, view, row, stratum in chosen:
        labels = ds[ds.object_views(ds.objects[obj].id)[view]].labels
        expected = 0 if labels["q"][row] else (1 if labels["collision_free"][row] else 2)
        assert stratum == expected
    assert sample_rows(ds, 12, seed=3) == chosen
    assert sample_rows(ds, 12, seed=4) != chosen


def test_row_grasp_is_the_labelled_grasp(store):
    """The world frame rebuilt from a row: x along the stored grasp's closing axis, centred
    between its contacts; z a collision-free hinge orientation of the hinge table (a region
    median: on a step or half-way between two free steps) for a free row, and the approach
    straight down onto the table, as near as the axis allows, for a colliding row."""
    ds = open_dataset(store)
    checked = {True: 0, False: 0}
    for commit in ds.objects:
        record = object_record(ds.object_group(commit.id))
        steps = record.hinge.free.shape[-1]
        for index in ds.object_views(commit.id):
            sample = ds[index]
            pose = sample.pose_index
            T_object = record.stable_poses.transforms[pose]
            labels = sample.labels
            for gid, quat, free in zip(
                labels["grasp_id"], labels["quaternion"], labels["collision_free"], strict=True
            ):
                T = row_grasp(record.grasps.contacts[gid], T_object, sample.T_world_camera, quat)
                axis = record.grasps.axes[gid]
                assert abs(T[:3, 0] @ (T_object[:3, :3] @ axis)) == pytest.approx(1.0, abs=1e-4)
                assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-5)
                contacts = record.grasps.contacts[gid] @ T_object[:3, :3].T + T_object[:3, 3]
                assert np.allclose(T[:3, 3], contacts.mean(axis=0))
                approach = T_object[:3, :3].T @ T[:3, 2]  # object frame
                z0 = reference_approach(axis[None])[0]
                y0 = np.cross(z0, axis)
                turn = np.arctan2(-approach @ y0, approach @ z0) % (2 * np.pi)
                position = turn / (2 * np.pi) * steps
                if free:
                    assert abs(2 * position - round(2 * position)) < 1e-3
                    below, above = int(np.floor(position + 1e-6)), int(np.ceil(position - 1e-6))
                    assert record.hinge.free[pose, gid, below % steps]
                    assert record.hinge.free[pose, gid, above % steps]
                else:
                    candidates = approach_directions(
                        axis[None], np.arange(steps) * 2 * np.pi / steps
                    )
                    down = -(T_object[:3, :3].T @ np.array([0.0, 0.0, 1.0]))
                    assert approach @ down >= (candidates[0] @ down).max() - 1e-6
                checked[bool(free)] += 1
    assert checked[True] > 50 and checked[False] > 50


def test_audit_command_reports_every_stratum(store, capsys):
    assert main(["audit", store, "--sample", "9", "--json", "-q"]) == 0
    report = AuditReport.model_validate_json(capsys.readouterr().out)
    assert [s.stratum for s in report.strata] == list(STRATA)
    assert len(report.trials) == 9
    for result in report.strata:
        mine = [t for t in report.trials if t.stratum == result.stratum]
        judged = [t for t in mine if t.outcome != "unstable_pose"]
        assert result.trials == len(mine) == 3 and result.judged == len(judged)
        assert result.successes == sum(t.success for t in judged)
        assert result.approach_contacts == sum(t.approach_contact for t in mine)
        if judged:
            assert result.ci_low <= result.rate <= result.ci_high
        assert sum(result.outcomes.values()) == result.trials
    assert set(report.collision_models.values()) <= {"hull", "source_pieces", "coacd"}
    assert sum(b.trials for b in report.calibration) == sum(
        s.judged for s in report.strata if s.stratum != "colliding_negative"
    )
    for trial in report.trials:
        assert trial.success == (trial.outcome == "lifted")
        assert (trial.stratum == "positive") == (
            trial.epsilon >= 0.5 and trial.stratum != "colliding_negative"
        )


def test_rows_of_one_grasp_in_one_pose_are_drawn_once(store):
    ds = open_dataset(store)
    chosen = sample_rows(ds, 3000, seed=0)  # more than the store has: every pair, once
    pairs = set()
    for obj, view, row, _ in chosen:
        sample = ds[ds.object_views(ds.objects[obj].id)[view]]
        pairs.add((obj, sample.pose_index, int(sample.labels["grasp_id"][row])))
    assert len(pairs) == len(chosen)


def test_audit_is_reproducible_whatever_the_workers(store):
    one = run_audit(store, 6, seed=1)
    assert run_audit(store, 6, seed=1).trials == one.trials
    assert run_audit(store, 6, seed=1, workers=2).trials == one.trials


def test_audit_writes_its_report_and_prints_the_table(store, tmp_path, capsys):
    out = tmp_path / "audit.json"
    assert main(["audit", store, "--sample", "3", "-q", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "positive" in printed and "95 % CI" in printed
    assert AuditReport.model_validate(json.loads(out.read_text())).sample == 3


def test_audit_refuses_bad_input(store, tmp_path, capsys):
    assert main(["audit", str(tmp_path), "--sample", "3", "-q"]) == 1
    assert "not a gpnet-datagen store" in capsys.readouterr().err
    bad = tmp_path / "audit.yaml"
    bad.write_text("friction: -1\nobject_mass: 0.2\n")
    assert main(["audit", store, "--config", str(bad), "-q"]) == 2
    assert "friction" in capsys.readouterr().err
    bad.write_text("mass: 0.2\n")
    assert main(["audit", store, "--config", str(bad), "-q"]) == 2
    assert "mass" in capsys.readouterr().err
    assert main(["audit", store, "--sample", "0", "-q"]) == 2
    assert main(["audit", store, "--workers", "0", "-q"]) == 2
    assert main(["audit", store, "--out", str(tmp_path / "no" / "a.json"), "-q"]) == 2
    assert "a.json: its folder" in capsys.readouterr().err


def test_audit_of_a_store_without_rows_says_so(tmp_path, capsys):
    url = str(tmp_path / "empty.zarr")
    handle = create_store(url, CONFIG, 0)
    write_failure(
        handle, "broken", "object", "no_faces", "the mesh has no faces", source="broken.obj"
    )
    assert main(["audit", url, "--sample", "3", "-q"]) == 1
    assert "no label rows" in capsys.readouterr().err


def test_sampled_friction_draws_per_trial_and_reports_calibration(store, tmp_path):
    """With ``friction: sampled`` each trial's friction is drawn from the labels' own
    N(0.4, sqrt(0.1)) clipped at 0, seeded by the trial (the same report twice), and the
    report gives each ε bin's mean ε and the weighted calibration error."""
    from gpnet_datagen.datagen.inspection.audit import calibration_error, trial_friction
    from gpnet_datagen.schemas.audit import AuditConfig

    sampled = AuditConfig(friction="sampled")
    labels = CONFIG.annotation.force_closure
    draws = np.array([trial_friction(sampled, labels, 0, "obj", 0, row) for row in range(4000)])
    assert draws.min() == 0.0  # clipped: about 10 % of N(0.4, 0.316) lies below 0
    assert np.mean(draws == 0) == pytest.approx(0.103, abs=0.02)
    assert np.mean(draws[draws > 0]) > 0.4
    assert trial_friction(sampled, labels, 0, "obj", 0, 7) == draws[7]
    assert trial_friction(AuditConfig(), labels, 0, "obj", 0, 7) == 0.4

    config_file = tmp_path / "audit.yaml"
    config_file.write_text("friction: sampled\n")
    out = tmp_path / "audit.json"
    assert (
        main(
            ["audit", store, "--sample", "9", "--config", str(config_file), "-q", "--out", str(out)]
        )
        == 0
    )
    report = AuditReport.model_validate_json(out.read_text())
    frictions = [t.friction for t in report.trials]
    assert len(set(frictions)) > 1 and report.audit.friction == "sampled"
    filled = [b for b in report.calibration if b.trials]
    for b in filled:
        assert b.low <= b.mean_epsilon <= b.high
    expected = sum(b.trials * abs(b.rate - b.mean_epsilon) for b in filled) / sum(
        b.trials for b in filled
    )
    assert report.calibration_error == pytest.approx(expected)
    assert calibration_error(report.calibration) == pytest.approx(expected)
    again = run_audit(store, 9, 0, AuditConfig(friction="sampled"))
    assert [t.friction for t in again.trials] == frictions


def test_an_object_named_like_a_scene_is_audited_apart_from_the_scene(tmp_path):
    """An object whose file is named like a scene (``scene-000000.obj``) takes another id,
    and it and that scene each replay their own rows, on their own data."""
    import shutil

    from conftest import CATALOGUE

    folder = tmp_path / "catalogue"
    folder.mkdir()
    for k, name in ((0, "scene-000000"), (1, "plain")):
        shutil.copy(CATALOGUE / f"{k:03d}" / f"{k:03d}.obj", folder / f"{name}.obj")
    url = str(tmp_path / "s.zarr")
    argv = ["run", "--catalogue", str(folder), "--output", url, "--preset", "mini"]
    assert main([*argv, "--scenes", "1", "--num-cpus", "2", "-q"]) == 0
    dataset = open_dataset(url)
    # the object's id steps aside from the scene's: the two tasks share the commits' names
    assert {c.id for c in dataset.objects} >= {"scene-000000-object"}
    assert [c.id for c in dataset.scenes] == ["scene-000000"]
    report = run_audit(url, 40, seed=0)
    scene_objects = set(dataset.scenes[0].object_ids)
    in_scene = [t for t in report.trials if t.scene_id is not None]
    alone = [t for t in report.trials if t.scene_id is None]
    assert in_scene and alone  # both groups were sampled, each replayed as what it is
    assert all(t.object_id in scene_objects for t in in_scene)
    views = {"scene-000000": dataset.scene_views("scene-000000")}
    assert all(t.view < len(views["scene-000000"]) for t in in_scene)


def test_audit_and_report_refuse_a_bad_out_before_any_work(store, tmp_path, capsys):
    """An --out that is a folder (audit) or a file (report) is refused at once, not after
    every lift test; a store that cannot be reached is said, not a traceback."""
    folder = tmp_path / "out"
    folder.mkdir()
    assert main(["audit", store, "--sample", "3", "-q", "--out", str(folder)]) == 2
    assert "is a folder, not a file" in capsys.readouterr().err
    afile = tmp_path / "afile"
    afile.write_text("")
    assert main(["report", store, "--out", str(afile)]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err
    assert main(["info", "s3://no-bucket/x.zarr", "--endpoint-url", "http://127.0.0.1:9"]) == 1
    assert "cannot be opened" in capsys.readouterr().err
