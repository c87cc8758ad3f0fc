"""Grippers from robot descriptions (SPEC §12): the hands that ship with pybullet, their
kinematics against the URDFs' own numbers, their collisions against the box model's, a run
with one, and the refusals of descriptions that cannot be used."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pybullet_data
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from conftest import CATALOGUE
from gpnet_datagen.datagen.cli import main
from gpnet_datagen.schemas.config import AnnotationConfig, GripperConfig, MeshConfig
from gpnet_datagen.storage.checks.data_digest import data_digest
from gpnet_datagen.storage.checks.validate import validate_store
from gpnet_datagen.storage.info import store_info
from gpnet_datagen.storage.store import open_store
from gpnet_datagen.storage.writer import read_manifest
from gpnet_datagen.workers import annotate_object
from gpnet_datagen.workers.grasps.hinge import hinge_frames, table_collisions
from gpnet_datagen.workers.hands.hand_collision import sweep_hand
from gpnet_datagen.workers.hands.hand_source import local_hand

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
DATA = Path(pybullet_data.getDataPath())


def preset(name: str) -> GripperConfig:
    return GripperConfig.model_validate(name)


def test_the_panda_hands_pads_are_the_width_apart_that_its_joints_give():
    """panda.urdf: the fingers' prismatic joints start 0.0584 m out of the hand along its z
    and move along ±y; each finger's collision mesh reaches 0.0538 m further. A width of
    0.05 m is each joint at 0.025 m (within the 0.3 mm by which the mesh's inner face sits
    inside the finger's frame), the pads 0.05 m apart across the hand's y, the TCP on the
    hand's axis 0.0584 + 0.0538 - pad_length / 2 out."""
    hand = local_hand(preset("panda").hand)
    s = hand.state_for_width(np.array([0.05]))
    q = hand.joint_values(s)
    assert q["panda_finger_joint1"][0] == pytest.approx(0.025, abs=3e-4)
    assert q["panda_finger_joint2"][0] == q["panda_finger_joint1"][0]  # the mimic
    assert hand.width(s)[0] == pytest.approx(0.05, abs=1e-9)
    pads = hand.pads(s)[0]  # tool axes
    assert np.linalg.norm(pads[1] - pads[0]) == pytest.approx(0.05, abs=2e-3)
    # the closing axis is the hand's y (either way), the approach its z
    R = hand.T_palm_tool[:3, :3]
    assert abs(R[:, 0] @ [0.0, 1.0, 0.0]) == pytest.approx(1.0, abs=1e-9)
    assert R[:, 2] @ [0.0, 0.0, 1.0] == pytest.approx(1.0, abs=1e-9)
    tcp = hand.tcp(s)[0]
    np.testing.assert_allclose(tcp, [0.0, 0.0, 0.0584 + 0.0538 - 0.01], atol=2e-4)
    lo, hi = hand.opening_range
    assert lo == pytest.approx(0.0, abs=1e-6) and hi == pytest.approx(0.08, abs=5e-4)


def _pr2_tips(angle: float) -> tuple[np.ndarray, np.ndarray]:
    """The PR2 fingertip boxes' corners in the gripper_pole frame at finger angle ``angle``,
    from pr2_gripper.urdf's numbers by hand: the left tip's box (0.03, 0.01, 0.02) at (0.105,
    -0.005, 0) in the left finger, turning about +z at (0.2, 0.01, 0); the right tip's boxes
    (0.03, 0.01, 0.02) at (0.105, 0.015, 0) and (0.01, 0.02, 0.02) at (0.095, 0.005, 0)
    turned (-pi, 0, -0.5), in the right finger turning about -z at (0.2, -0.01, 0)."""
    unit = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) / 2

    def box(size, xyz, rpy=(0.0, 0.0, 0.0)):
        return (unit * size) @ Rotation.from_euler("xyz", rpy).as_matrix().T + xyz

    left = box((0.03, 0.01, 0.02), (0.105, -0.005, 0.0))
    right = np.concatenate(
        [
            box((0.03, 0.01, 0.02), (0.105, 0.015, 0.0), (-np.pi, 0.0, 0.0)),
            box((0.01, 0.02, 0.02), (0.095, 0.005, 0.0), (-np.pi, 0.0, -0.5)),
        ]
    )
    turn_left = Rotation.from_euler("z", angle).as_matrix()
    turn_right = Rotation.from_euler("z", -angle).as_matrix()
    return left @ turn_left.T + [0.2, 0.01, 0.0], right @ turn_right.T + [0.2, -0.01, 0.0]


def test_the_pr2_grippers_width_at_its_joint_limits_matches_its_tips():
    """The PR2's revolute fingers: at the upper limit (0.548 rad) the gap across the closing
    axis between the tips' pads (their corners within pad_length of the fingertip along the
    approach) is the hand's widest opening; closed, the tips touch (no gap)."""
    hand = local_hand(preset("pr2").hand)
    lo, hi = hand.opening_range
    R = hand.T_palm_tool[:3, :3]  # tool axes in the pole's frame
    left, right = (corners @ R for corners in _pr2_tips(0.548))  # tool axes
    # finger 0 is the one on the closing axis' negative side
    sides = sorted([left, right], key=lambda c: float(c[:, 0].mean()))
    tip = max(float(c[:, 2].max()) for c in sides)
    pads = [c[c[:, 2] >= c[:, 2].max() - hand.pad_length] for c in sides]
    gap = float(pads[1][:, 0].min() - pads[0][:, 0].max())
    assert tip > 0.3 and hi == pytest.approx(gap, abs=1e-3)
    assert lo == pytest.approx(0.0, abs=1e-6)
    # a width between is found by the one-dimensional search, and it is met exactly
    s = hand.state_for_width(np.array([0.03, 0.07]))
    np.testing.assert_allclose(hand.width(s), [0.03, 0.07], atol=1e-9)
    assert np.all(np.diff(hand.width(np.linspace(0, 1, 50))) > 0)


def test_a_cube_on_the_table_the_pandas_palm_is_blocked_where_the_boxes_are_free():
    """A 5 cm cube on the table, grasped across two side faces at mid-height with a level
    approach: the box model's palm is 4 cm thick across the approach (2 cm below the grasp
    centre, which is 2.5 cm up), so it clears the table; the Panda's hand is 6.3 cm thick
    there (hand.obj spans ±0.0316 m along the hand's x, the tool frame's y), so it reaches
    0.0066 m below the table top and the orientation is blocked."""
    box, panda = preset("box"), preset("panda")
    hand = local_hand(panda.hand)
    centres = np.array([[0.0, 0.0, 0.0]])  # object frame: the cube's centre
    axes = np.array([[1.0, 0.0, 0.0]])
    frames = hinge_frames(centres, axes, box.num_hinge_steps)  # (1, 24, 4, 4)
    T_world_object = np.eye(4)[None]
    T_world_object[0, 2, 3] = 0.025  # resting on the table top z = 0
    level = np.flatnonzero(np.abs(frames[0, :, 2, 2]) < 1e-9)  # approach in the table plane
    assert len(level) == 2
    swept = sweep_hand(hand, np.array([0.05]), panda)
    box_blocked = table_collisions(frames, T_world_object, box, 0.0)[0, 0]
    hand_blocked = table_collisions(frames, T_world_object, panda, 0.0, swept)[0, 0]
    assert not box_blocked[level].any() and hand_blocked[level].all()
    # by hand: the lowest point of the hand's body at a level approach (the wrist behind it,
    # panda_link7, reaches lower still: 0.044 m from the axis)
    T = T_world_object[0] @ frames[0, level[0]]
    lowest = {
        hand.links[link]: float(trimesh.transform_points(swept.shapes[e][0][0], T)[:, 2].min())
        for e, link in enumerate(hand.hull_links)
    }
    assert lowest["panda_hand"] == pytest.approx(0.025 - 0.0316, abs=1e-3)
    assert lowest["panda_link7"] == pytest.approx(0.025 - 0.044, abs=1e-3)
    # from straight above, both are free of the table
    top = int(np.argmin(frames[0, :, 2, 2]))  # approach pointing down
    assert not box_blocked[top] and not hand_blocked[top]


def test_grasps_wider_than_the_hand_opens_are_not_candidates():
    """A 9 cm cube: the Panda opens 8 cm, so no grasp across its faces is sampled, only
    narrower ones near its edges (the box model, which does not bound the width, samples
    9 cm ones); a 5 cm cube gives free positives."""
    wide = trimesh.creation.box(extents=(0.09, 0.09, 0.09))
    small = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
    mesh = MeshConfig(rescale="none")
    panda = AnnotationConfig(mesh=mesh, gripper=preset("panda"))
    boxes = AnnotationConfig(mesh=mesh)
    widest = local_hand(panda.gripper.hand).opening_range[1]
    assert annotate_object(wide, boxes, 0, object_id="wide").grasps.widths.max() > 0.089
    assert annotate_object(wide, panda, 0, object_id="wide").grasps.widths.max() <= widest
    record = annotate_object(small, panda, 0, object_id="small")
    assert record.grasps.widths.max() <= local_hand(panda.gripper.hand).opening_range[1]
    assert record.hinge.positive.any()


@pytest.fixture(scope="module")
def panda_runs(tmp_path_factory):
    """Two objects of the default catalogue with ``gripper: panda``, on 1 and on 2 workers."""
    folder = tmp_path_factory.mktemp("panda")
    catalogue = folder / "catalogue"
    for name in ("000", "001"):
        shutil.copytree(CATALOGUE / name, catalogue / name)
    config = folder / "panda.yaml"
    config.write_text(
        "annotation:\n  gripper: panda\n  sampling: {target_grasps: 20}\n"
        "  stable_poses: {max_poses: 1}\ncameras:\n  views_per_pose: 2\n"
    )
    urls = {}
    for workers in (1, 2):
        url = str(folder / f"w{workers}.zarr")
        args = ["run", "--num-cpus", str(workers), "--quiet", "--config", str(config)]
        assert main([*args, "--catalogue", str(catalogue), "--output", url]) == 0
        urls[workers] = url
    return urls


def test_a_run_with_the_panda_validates_and_is_the_same_with_one_and_two_workers(panda_runs):
    url = panda_runs[2]
    assert validate_store(url) == []
    assert data_digest(panda_runs[1]) == data_digest(url)
    manifest = read_manifest(open_store(url, read_only=True))
    hand = manifest.config.annotation.gripper.hand
    assert hand is not None and hand.preset == "panda"
    assert hand.urdf_sha256 is not None and hand.opening_range is not None
    info = store_info(url)
    assert info["gripper"].startswith("panda (panda, urdf sha256 ")
    assert info["views"] > 0 and info["positive_rows"] > 0
    # the box model's store of the same catalogue has another config digest
    assert (
        manifest.config.digest()
        != manifest.config.model_copy(update={"annotation": AnnotationConfig()}).digest()
    )


PANDA = DATA / "franka_panda" / "panda.urdf"


def _urdf_variant(tmp_path: Path, text: str, name: str = "hand.urdf") -> Path:
    folder = tmp_path / "hand"
    if not folder.exists():
        shutil.copytree(PANDA.parent / "meshes", folder / "meshes")
    path = folder / name
    path.write_text(text)
    return path


def _config(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "config.yaml"
    path.write_text(body)
    return path


def _urdf_config(urdf: Path, palm: str = "panda_hand", joints: str = "panda_finger_joint1") -> str:
    return (
        "annotation:\n  gripper:\n    hand:\n"
        f"      urdf: {urdf}\n      palm_link: {palm}\n      finger_joints: [{joints}]\n"
    )


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("not_xml", "does not parse as XML"),
        ("no_palm", "palm link 'panda_palm' is not in it"),
        ("no_joint", "finger joint 'panda_finger_joint9' is not in it"),
        ("no_mesh", "finger.obj"),
        ("narrow", "narrower than mesh.width_min"),
        ("preset", "is not a preset"),
    ],
)
def test_a_description_that_cannot_be_used_is_refused_before_anything_starts(
    tmp_path, capsys, case, message
):
    text = PANDA.read_text()
    output = tmp_path / "out.zarr"
    if case == "not_xml":
        body = _urdf_config(_urdf_variant(tmp_path, text[: len(text) // 2]))
    elif case == "no_palm":
        body = _urdf_config(_urdf_variant(tmp_path, text), palm="panda_palm")
    elif case == "no_joint":
        body = _urdf_config(_urdf_variant(tmp_path, text), joints="panda_finger_joint9")
    elif case == "no_mesh":
        urdf = _urdf_variant(tmp_path, text)
        (urdf.parent / "meshes" / "collision" / "finger.obj").unlink()
        body = _urdf_config(urdf)
    elif case == "narrow":
        body = "annotation:\n  gripper: panda\n  mesh:\n    width_min: 0.09\n    width_max: 0.1\n"
    else:
        body = "annotation:\n  gripper: robotiq\n"
    config = _config(tmp_path, body)
    status = main(["run", "--quiet", "--config", str(config), "--output", str(output)])
    assert status == 2
    assert message in capsys.readouterr().err
    assert not output.exists()


def test_in_a_scene_the_hand_is_blocked_by_the_neighbour_and_the_board_above():
    """Two 5 cm cubes 1 cm apart on the table, a board 3 cm above them: the Panda's free
    orientations in the scene are a subset of each cube's own, fewer with the neighbour,
    fewer again under the board, and no approach from straight above stays free under it."""
    from gpnet_datagen.workers.scenes.scene_grasps import scene_free

    panda = preset("panda")
    config = AnnotationConfig(mesh=MeshConfig(rescale="none"), gripper=panda)
    hand = local_hand(panda.hand)
    cube = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
    records = [annotate_object(cube, config, seed, object_id=f"c{seed}") for seed in (0, 1)]
    T = np.tile(np.eye(4), (2, 1, 1))
    T[:, 2, 3] = 0.025
    T[1, 0, 3] = 0.06
    alone = [
        r.hinge.object_free
        & ~table_collisions(
            hinge_frames(r.grasps.centres, r.grasps.axes, panda.num_hinge_steps),
            T[k][None],
            panda,
            0.0,
            sweep_hand(hand, r.grasps.widths, panda),
        )[0]
        for k, r in enumerate(records)
    ]
    beside = scene_free(records, T, panda, 0.0, hand=hand)
    board = np.array([[[-0.5, -0.5, 0.08], [0.5, 0.5, 0.1]]])
    under = scene_free(records, T, panda, 0.0, board, (0.08, 0.08, 0.1), hand=hand)
    for k in range(2):
        assert not (beside[k] & ~alone[k]).any() and not (under[k] & ~beside[k]).any()
        assert beside[k].sum() < alone[k].sum() and under[k].sum() < beside[k].sum()
        frames = hinge_frames(records[k].grasps.centres, records[k].grasps.axes, 24)
        down = frames[..., 2, 2] < -0.99  # approach straight down
        assert down.any() and not under[k][down].any()


def test_two_grippers_differ_only_where_the_gripper_matters():
    """One object annotated for the box model and for the Panda: the same prepared mesh, stable
    poses and settle, and the same depth in every view; the grasps differ only by the Panda's
    opening (no candidate wider than it), and the hinge and labels by its geometry."""
    from gpnet_datagen.render import iter_views
    from gpnet_datagen.schemas.config import CameraConfig, RenderConfig

    source = CATALOGUE / "001" / "001.urdf"
    box, panda = AnnotationConfig(), AnnotationConfig(gripper=preset("panda"))
    a, b = (annotate_object(source, c, 0, object_id="001") for c in (box, panda))
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.stable_poses.transforms, b.stable_poses.transforms)
    np.testing.assert_array_equal(a.settle.moved, b.settle.moved)
    assert b.grasps.widths.max() <= local_hand(panda.gripper.hand).opening_range[1]
    cameras = CameraConfig(views_per_pose=2)
    views = [list(iter_views(r, cameras, RenderConfig(), 0, 0.0)) for r in (a, b)]
    assert len(views[0]) == len(views[1])
    for x, y in zip(*views, strict=True):
        np.testing.assert_array_equal(x.depth, y.depth)
        np.testing.assert_array_equal(x.T_world_camera, y.T_world_camera)


def test_the_pal_preset_is_pals_description_at_the_authors_opening_and_runs_their_trials():
    """``gripper: pal`` (workers/hands/pal_gripper.urdf): PAL's finger collision boxes,
    0.01 x 0.05 x 0.11 m, 5 mm outside the closing plane and 0.165 m below the palm, so their
    inner faces meet at joint 0 and the width is the two joints' sum; each joint 0-0.04 m
    along ±x (the authors' 0.08 m), 28 N; the palm the 0.1033 x 0.078 x 0.1163 m bounding box
    of PAL's palm collision mesh. The TCP lies on the palm's axis 0.22 - pad_length / 2 below
    it, the approach the palm's -z. The authors' trials run with it: the oracle's five
    grasps of a 5 cm cube, each executed from the same state, all lift."""
    from gpnet_datagen.datagen.driver import resolve_run_gripper
    from gpnet_datagen.datagen.trials.trial import Protocol, run_trials
    from gpnet_datagen.schemas.config import RunConfig
    from gpnet_datagen.schemas.evaluate import TrialConfig
    from gpnet_datagen.workers.hands.hand_source import read_hand_files
    from gpnet_datagen.workers.hands.urdf import parse_urdf

    gripper = preset("pal")
    assert gripper.name == "pal" and gripper.hand is not None
    description = parse_urdf(read_hand_files(gripper.hand).urdf)
    boxes = {
        link: [(g.kind, tuple(g.size), tuple(g.origin[:3, 3])) for g in elements]
        for link, elements in description.links.items()
    }
    assert boxes == {
        "gripper_link": [("box", (0.1033, 0.078, 0.1163), (0.0, 0.0, -0.03995))],
        "gripper_right_finger_link": [("box", (0.01, 0.05, 0.11), (0.005, 0.0, -0.165))],
        "gripper_left_finger_link": [("box", (0.01, 0.05, 0.11), (-0.005, 0.0, -0.165))],
    }
    for name, sign in (("gripper_right_finger_joint", 1.0), ("gripper_left_finger_joint", -1.0)):
        joint = description.joints[name]
        assert (joint.kind, joint.lower, joint.upper) == ("prismatic", 0.0, 0.04)
        np.testing.assert_array_equal(joint.axis, [sign, 0.0, 0.0])
    assert read_hand_files(gripper.hand).urdf.count(b'effort="28.0"') == 2
    hand = local_hand(gripper.hand)
    assert hand.opening_range == pytest.approx((0.0, 0.08), abs=1e-9)
    s = hand.state_for_width(np.array([0.05]))
    q = hand.joint_values(s)
    assert q["gripper_left_finger_joint"][0] == pytest.approx(0.025, abs=1e-9)
    assert q["gripper_right_finger_joint"][0] == pytest.approx(0.025, abs=1e-9)
    R = hand.T_palm_tool[:3, :3]
    assert abs(R[:, 0] @ [1.0, 0.0, 0.0]) == pytest.approx(1.0, abs=1e-9)
    assert R[:, 2] @ [0.0, 0.0, -1.0] == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(hand.tcp(s)[0], [0.0, 0.0, -(0.22 - hand.pad_length / 2)])

    as_is = {"rescale": "none"}
    config = RunConfig.model_validate({"annotation": {"gripper": "pal", "mesh": as_is}})
    config, files = resolve_run_gripper(config)
    cube = annotate_object(
        trimesh.creation.box(extents=(0.05, 0.05, 0.05)), config.annotation, 0,
        object_id="cube", hand=hand,
    )  # fmt: skip
    trials = TrialConfig(protocol="authors", trials=1)
    results = run_trials(cube, Protocol(config, "oracle", trials, 0, files))
    assert [r.proposal for r in results] == [0, 1, 2, 3, 4]
    assert all(r.outcome == "success" for r in results), [r.outcome for r in results]
