"""``datagen audit``: stratified rows of a real store replayed as lift tests."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import catalogue_urdf
from datagen.audit import row_grasp, run_audit, sample_rows, wilson_interval
from datagen.cli import main
from render import render_views
from schemas.audit import STRATA, AuditReport
from schemas.config import RunConfig
from storage.reader import open_dataset
from storage.records import object_record
from storage.writer import create_store, write_object
from workers import annotate_object

CONFIG = RunConfig.model_validate(
    {
        "annotation": {"sampling": {"target_grasps": 40}, "stable_poses": {"max_poses": 2}},
        "cameras": {"views_per_pose": 3},
    }
)


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> str:
    url = str(tmp_path_factory.mktemp("audit") / "run.zarr")
    handle = create_store(url, CONFIG, 0)
    for index in (3, 8):
        record = annotate_object(catalogue_urdf(index), CONFIG.annotation, 0)
        write_object(handle, record, render_views(record, CONFIG.cameras, CONFIG.render, 0, 0.0))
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
        labels = ds[ds.object_views(ds.objects[obj].object_id)[view]].labels
        expected = 0 if labels["q"][row] else (1 if labels["collision_free"][row] else 2)
        assert stratum == expected
    assert sample_rows(ds, 12, seed=3) == chosen
    assert sample_rows(ds, 12, seed=4) != chosen


def test_row_grasp_closes_along_the_grasp_axis(store):
    """The world frame rebuilt from a row: x along the stored grasp's closing axis, centred
    between its contacts, z (the approach) pointing from the row's visible side."""
    ds = open_dataset(store)
    for commit in ds.objects:
        record = object_record(ds.object_group(commit.object_id))
        for index in ds.object_views(commit.object_id):
            sample = ds[index]
            T_object = record.stable_poses.transforms[sample.pose_index]
            for gid, quat in zip(
                sample.labels["grasp_id"], sample.labels["quaternion"], strict=True
            ):
                T = row_grasp(record.grasps.contacts[gid], T_object, sample.T_world_camera, quat)
                axis = T_object[:3, :3] @ record.grasps.axes[gid]
                assert abs(T[:3, 0] @ axis) == pytest.approx(1.0, abs=1e-4)
                assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-5)
                contacts = record.grasps.contacts[gid] @ T_object[:3, :3].T + T_object[:3, 3]
                assert np.allclose(T[:3, 3], contacts.mean(axis=0))


def test_audit_command_reports_every_stratum(store, capsys):
    assert main(["audit", store, "--sample", "9", "--json", "-q"]) == 0
    report = AuditReport.model_validate_json(capsys.readouterr().out)
    assert [s.stratum for s in report.strata] == list(STRATA)
    assert len(report.trials) == 9
    for result in report.strata:
        mine = [t for t in report.trials if t.stratum == result.stratum]
        assert result.trials == len(mine) == 3
        assert result.successes == sum(t.success for t in mine)
        assert result.ci_low <= result.rate <= result.ci_high
        assert sum(result.outcomes.values()) == result.trials
    assert set(report.collision_models.values()) <= {"hull", "source_pieces", "vhacd"}
    assert sum(b.trials for b in report.calibration) == 6
    for trial in report.trials:
        assert trial.success == (trial.outcome == "lifted")
        assert (trial.stratum == "positive") == (
            trial.epsilon >= 0.5 and trial.stratum != "colliding_negative"
        )


def test_audit_is_reproducible(store):
    first, second = run_audit(store, 6, seed=1), run_audit(store, 6, seed=1)
    assert first.trials == second.trials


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
