"""`datagen evaluate`: the paper's simulated grasp trials (SPEC §13), from analytic cubes to
the post-processing of a model's maps, determinism across workers and the refusals."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest
import trimesh

from conftest import CATALOGUE
from gpnet_datagen.datagen.catalogue import object_ids, resolve_catalogue
from gpnet_datagen.datagen.cli import main
from gpnet_datagen.datagen.trials.evaluate import evaluate
from gpnet_datagen.datagen.trials.trial import (
    Protocol,
    Simulators,
    execute,
    model_policy,
    oracle_policy,
    run_trials,
    trial_config,
    trial_view,
)
from gpnet_datagen.schemas.config import RunConfig
from gpnet_datagen.schemas.evaluate import TrialConfig
from gpnet_datagen.workers import annotate_object
from gpnet_datagen.workers.grasps.proposals import camera_grasps, rows_to_maps, select_proposals

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
AS_IS = RunConfig.model_validate({"annotation": {"mesh": {"rescale": "none"}}})


@pytest.fixture(scope="module")
def cube():
    """A 5 cm cube, annotated at its own size."""
    mesh = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
    return annotate_object(mesh, AS_IS.annotation, 0, object_id="cube")


def test_the_oracle_lifts_a_5cm_cube_in_every_trial(cube):
    results = run_trials(cube, Protocol(AS_IS, "oracle", TrialConfig(trials=5)))
    assert [r.outcome for r in results] == ["success"] * 5
    assert all(r.epsilon is not None and r.epsilon >= 0.5 for r in results)
    assert all(r.rise > 0.05 for r in results)


def test_a_cube_wider_than_the_opening_is_never_lifted():
    """A 12 cm cube and the 8 cm opening: no positive row, so no proposal; the random
    policy's grasps do not lift it either."""
    mesh = trimesh.creation.box(extents=(0.12, 0.12, 0.12))
    wide = annotate_object(mesh, AS_IS.annotation, 0, object_id="wide")
    trials = TrialConfig(trials=3)
    oracle = run_trials(wide, Protocol(AS_IS, "oracle", trials))
    assert {r.outcome for r in oracle} <= {"missed", "no_proposal"}
    floor = run_trials(wide, Protocol(AS_IS, "random", trials))
    assert not any(r.outcome == "success" for r in floor)


def test_a_plateau_of_equal_peaks_is_thinned_in_pixel_order():
    """A 200 × 200 plateau of equal q makes 40,000 peaks: they are taken in (v, u) order and
    each suppresses the rest within the peak distance, so with a distance of 4 the kept
    pixels are the first ten of the grid of every fifth pixel, row by row."""
    q = np.zeros((240, 240))
    q[20:220, 20:220] = 0.9
    quaternion = np.broadcast_to([1.0, 0, 0, 0], (240, 240, 4))
    width = np.full((240, 240), 0.05)
    proposals = select_proposals(q, quaternion, width, 4, 0.4, 10)
    expected = [(20 + 5 * i, 20) for i in range(10)]  # (u, v): the plateau's first row
    assert proposals.uv.tolist() == [list(uv) for uv in expected]
    assert len(select_proposals(q, quaternion, width, 4, 0.4, 2000)) == 40 * 40


def test_post_processing_keeps_peaks_apart_and_reprojects_the_rows_tcp(cube):
    """The oracle's rows of a trial view as a model's maps (q = ε at each row): the proposals
    are local maxima above 0.4, at least 5 pixels apart (more than the peak distance of 4),
    at most 10, best first; each one's TCP re-projected from the clean depth is the row's own
    (tcp_uv at tcp_depth) to within the depth's agreement with the contact (SPEC §7a)."""
    config, trials = trial_config(AS_IS, TrialConfig(noise=False)), TrialConfig(noise=False)
    seen = trial_view(cube, 0, config, trials, 0)
    labels = seen.view.labels
    q, quaternion, width = rows_to_maps(
        seen.depth.shape, labels.uv, labels.epsilon, labels.quaternion, labels.width
    )
    proposals = select_proposals(q, quaternion, width, 4, 0.4, 10)
    assert 1 <= len(proposals) <= 10 and np.all(proposals.q > 0.4)
    assert np.all(np.diff(proposals.q) <= 0)
    gaps = np.abs(proposals.uv[:, None] - proposals.uv[None]).max(axis=-1)
    assert np.all(gaps[~np.eye(len(proposals), dtype=bool)] > 4)
    for u, v in proposals.uv:  # a peak: nothing larger within 4 pixels
        assert q[v, u] == q[max(0, v - 4) : v + 5, max(0, u - 4) : u + 5].max()
    # fewer allowed: the best ones
    assert np.array_equal(select_proposals(q, quaternion, width, 4, 0.4, 2).uv, proposals.uv[:2])
    T = camera_grasps(proposals, seen.depth, seen.camera.intrinsics)
    row = [int(np.flatnonzero((labels.uv == uv).all(axis=1))[0]) for uv in proposals.uv]
    k = seen.camera.intrinsics
    tcp_u, tcp_v = labels.tcp_uv[row, 0], labels.tcp_uv[row, 1]
    z = labels.tcp_depth[row]
    expected = np.stack([(tcp_u - k[0, 2]) / k[0, 0] * z, (tcp_v - k[1, 2]) / k[1, 1] * z, z], -1)
    np.testing.assert_allclose(T[:, :3, 3], expected, atol=2e-3)


def test_the_model_interface_executes_its_best_proposal(cube):
    """A stand-in model that turns the trial's oracle rows into maps (q = 1 at positives)
    proposes and lifts the cube through the post-processing, like the oracle does."""
    trials = TrialConfig()
    config = trial_config(AS_IS, trials)
    with Simulators(Protocol(config, "model", trials), config) as simulators:
        seen = trial_view(cube, 1, config, trials, 0)
        labels = seen.view.labels
        score = labels.q * labels.epsilon

        def stand_in(depth, intrinsics):
            assert depth is seen.depth and intrinsics is seen.camera.intrinsics
            return rows_to_maps(depth.shape, labels.uv, score, labels.quaternion, labels.width)

        choice = model_policy(seen, stand_in, trials)
        assert len(choice.proposals) and choice.proposals.q[0] == score.max()
        assert [e.outcome for e in execute(seen, choice, simulators, trials)] == ["success"]
        assert [e.outcome for e in execute(seen, oracle_policy(seen), simulators, trials)] == [
            "success"
        ]


def test_the_same_seed_gives_the_same_trials_with_one_and_two_workers():
    catalogue = resolve_catalogue(str(CATALOGUE / "000"))
    entries = catalogue.entries + resolve_catalogue(str(CATALOGUE / "001")).entries
    ids = object_ids(entries)
    trials = TrialConfig(trials=2)
    one, _ = evaluate(entries, ids, Protocol(RunConfig(), "oracle", trials, 3), workers=1)
    two, pictures = evaluate(entries, ids, Protocol(RunConfig(), "oracle", trials, 3), workers=2)

    def outcomes(report):
        return [r.model_dump(exclude={"seconds"}) for r in report.results]

    assert outcomes(one) == outcomes(two) and len(one.results) == 4
    assert one.overall == two.overall and one.outcomes == two.outcomes
    assert set(pictures) <= set(one.outcomes) and all(
        p[:4] == b"\x89PNG" for p in pictures.values()
    )


def test_the_command_writes_its_report_and_page(tmp_path, capsys):
    folder = tmp_path / "catalogue"
    shutil.copytree(CATALOGUE / "000", folder / "000")
    report, page = tmp_path / "trials.json", tmp_path / "page"
    args = ["evaluate", "--catalogue", str(folder), "--trials", "2", "--policy", "random", "-q"]
    assert main([*args, "--json", str(report), "--out", str(page)]) == 0
    out = capsys.readouterr().out
    assert "policy random, 2 trials per object" in out and "success" in out
    written = json.loads(report.read_text())
    assert written["policy"] == "random" and written["overall"]["trials"] == 2
    assert (page / "index.html").exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--trials", "0"], "--trials must be >= 1"),
        (["--policy", "model"], "--policy model needs --checkpoint"),
        (["--checkpoint", "x.pt"], "--checkpoint is for --policy model"),
        (["--catalogue", "BROKEN"], "no object of the catalogue could be used"),
    ],
)
def test_bad_input_is_refused_with_exit_2(tmp_path, capsys, args, message):
    if "BROKEN" in args:
        broken = tmp_path / "broken"
        broken.mkdir()
        (broken / "flat.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
        args = [str(broken) if a == "BROKEN" else a for a in args]
    assert main(["evaluate", "--trials", "1", "-q", *args]) == 2
    assert message in capsys.readouterr().err


def test_clutter_removal_removes_what_it_lifts_and_stops_after_two_failures(cube):
    """Two 5 cm cubes arranged on the table: each round's scene holds one object fewer than
    the last exactly when the last lifted one (2, then 1), and the oracle lifts both; two 12 cm
    cubes are never lifted: two failed rounds, both with 2 objects, nothing removed."""
    from gpnet_datagen.datagen.trials.clutter_trials import clear_scene
    from gpnet_datagen.workers.scenes.clutter_scene import AnnotatedObjects

    config = RunConfig.model_validate(
        {"annotation": {"mesh": {"rescale": "none"}}, "scenes": {"arranged_objects": [2, 2]}}
    )
    wide = annotate_object(
        trimesh.creation.box(extents=(0.12, 0.12, 0.12)), config.annotation, 0, object_id="w"
    )
    for records, lifted in (({"a": cube, "b": cube}, True), ({"v": wide, "w": wide}, False)):
        records = {k: r.model_copy(update={"object_id": k}) for k, r in records.items()}
        out = clear_scene(
            "scene-000000", sorted(records), AnnotatedObjects(records.__getitem__),
            Protocol(config, "oracle", TrialConfig()),
        )  # fmt: skip
        counts, outcomes = out["objects_per_round"], out["outcomes"]
        assert out["objects"] == 2 and out["round_of"] == list(range(len(counts)))  # strict: 1
        expected = [2]
        for outcome in outcomes[:-1]:
            expected.append(expected[-1] - (outcome == "success"))
        assert counts == expected
        if lifted:
            assert counts == [2, 1] and outcomes == ["success", "success"]
            assert out["removed"] == 2
        else:
            assert counts == [2, 2] and "success" not in outcomes and out["removed"] == 0


def test_after_a_removal_what_it_held_up_settles_again(cube):
    """A cube left 3 cm above the table (where a lifted neighbour held it) comes down to rest
    on the table when the scene settles again; one resting stays where it was."""
    from gpnet_datagen.datagen.trials.clutter_trials import _moved, resettle
    from gpnet_datagen.workers.scenes.clutter_scene import AnnotatedObjects, build_scene

    config = RunConfig.model_validate(
        {"annotation": {"mesh": {"rescale": "none"}}, "scenes": {"arranged_objects": [2, 2]}}
    )
    records = {k: cube.model_copy(update={"object_id": k}) for k in "ab"}
    scene, recs = build_scene("scene-000000", ["a", "b"], AnnotatedObjects(records.__getitem__),
                              config, 0)  # fmt: skip
    rest = scene.T_world_object.copy()
    lifted = rest.copy()
    lifted[1, 2, 3] += 0.03
    T, kept = resettle(_moved(scene, [0, 1], lifted), recs, [0, 1], config)
    assert kept == [0, 1]
    np.testing.assert_allclose(T[:, 2, 3], rest[:, 2, 3], atol=2e-3)
    np.testing.assert_allclose(T[0, :2, 3], rest[0, :2, 3], atol=2e-3)


def test_a_proposal_on_no_object_is_executed_in_clutter_as_alone(cube):
    """A proposal on a background pixel is executed on the nearest object (and misses), in a
    single-object trial and in a clutter round alike: never recorded as no proposal."""
    from gpnet_datagen.datagen.trials.clutter_trials import clutter_round
    from gpnet_datagen.datagen.trials.trial import Choice
    from gpnet_datagen.workers.grasps.proposals import Proposals
    from gpnet_datagen.workers.scenes.clutter_scene import AnnotatedObjects, build_scene

    trials = TrialConfig(noise=False)
    single = trial_config(AS_IS, trials)
    config = RunConfig.model_validate(
        {"annotation": {"mesh": {"rescale": "none"}}, "scenes": {"arranged_objects": [2, 2]}}
    )
    records = {k: cube.model_copy(update={"object_id": k}) for k in "ab"}
    scene, recs = build_scene("scene-000000", ["a", "b"], AnnotatedObjects(records.__getitem__),
                              config, 0)  # fmt: skip
    for seen, cfg in (
        (trial_view(cube, 0, single, trials, 0), single),
        (clutter_round(scene, recs, config, trials, 0, 0), config),
    ):
        v, u = np.argwhere((seen.view.instance == 0) & (seen.depth > 0))[0]
        off = Choice(Proposals(np.array([[u, v]]), np.ones(1), np.array([[0.0, 1, 0, 0]]),
                               np.array([0.05])))  # fmt: skip
        with Simulators(Protocol(cfg, "oracle", trials), cfg) as simulators:
            (done,) = execute(seen, off, simulators, trials)
        assert done.lift is not None and done.target is not None
        assert done.outcome in {"missed", "collision"}


def test_the_trials_use_the_gripper_the_labels_were_made_for():
    """With gripper: panda the labels, the random floor's free orientations and the lift are
    the Panda's: its oracle lifts the 5 cm cube too, the hand loaded from its URDF."""
    from gpnet_datagen.datagen.driver import resolve_run_gripper
    from gpnet_datagen.workers.hands.hand_source import hand_from_files

    config = RunConfig.model_validate(
        {"annotation": {"mesh": {"rescale": "none"}, "gripper": "panda"}}
    )
    config, files = resolve_run_gripper(config)
    hand = hand_from_files(config.annotation.gripper.hand, files)
    mesh = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
    record = annotate_object(mesh, config.annotation, 0, object_id="cube", hand=hand)
    trials = TrialConfig(trials=3)
    results = run_trials(record, Protocol(config, "oracle", trials, 0, files))
    assert [r.outcome for r in results] == ["success"] * 3
    assert all(r.width is not None and r.width <= hand.opening_range[1] for r in results)
