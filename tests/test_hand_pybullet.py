"""A robot description's hand in pybullet (SPEC §12): the URDF the lift audit loads agrees
with the hulls the labels were checked with, and it lifts what it grasps."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pybullet
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from conftest import catalogue_urdf, small_config
from gpnet_datagen.datagen.cli import main
from gpnet_datagen.datagen.inspection.audit import hand_files_for
from gpnet_datagen.schemas.audit import AuditConfig, AuditReport
from gpnet_datagen.schemas.config import GripperConfig, TableConfig
from gpnet_datagen.workers.frames import xyzw_from_matrix
from gpnet_datagen.workers.hands.hand_collision import mesh_collisions, sweep_hand
from gpnet_datagen.workers.hands.hand_pybullet import load_hand, set_opening, write_hand_urdf
from gpnet_datagen.workers.hands.hand_source import (
    hand_from_files,
    read_hand_files,
    resolve_gripper,
)
from gpnet_datagen.workers.mesh.mesh_io import load_source
from gpnet_datagen.workers.physics.lift import LiftSimulator

AUDIT = AuditConfig()
# Bullet pads every convex hull it makes of a mesh (a URDF's, or createCollisionShape's) with
# a 1 mm collision margin, and a concave triangle mesh with another 1 mm; boxes and spheres
# are exact (measured: a probe at a known gap reads the gap less 1 mm, 2 mm, or exactly).
# Its box-box test also misses shallow edge-edge overlaps (a fingertip box against the 6 cm
# box, up to 0.7 mm, that an exact LP finds). So pybullet and the exact hulls may disagree
# only where pybullet's distance lies within the band of those two margins.
BAND = 0.002  # m


@pytest.fixture(scope="module")
def hands():
    out = {}
    for name in ("panda", "pr2"):
        gripper = GripperConfig.model_validate(name)
        files = read_hand_files(gripper.hand)
        out[name] = (gripper, files, hand_from_files(gripper.hand, files))
    return out


def _target(client: int, name: str):
    """(vertices (V, 3), faces (F, 3), inside test or None, pybullet body) of a static target
    at the world origin: the 6 cm box (a solid: a hand element wholly inside it counts), or
    catalogue mesh 000 as concave triangles (as fcl and Bullet both see it)."""
    p = pybullet
    if name == "box":
        box = trimesh.creation.box((0.06, 0.06, 0.06))
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.03] * 3, physicsClientId=client)

        def inside(points):
            return (np.abs(points) <= 0.03).all(axis=-1)

        vertices, faces = np.asarray(box.vertices), np.asarray(box.faces)
    else:
        raw = load_source(catalogue_urdf(0), "000")
        vertices = np.asarray(raw.vertices) - np.asarray(raw.vertices).mean(axis=0)
        faces, inside = np.asarray(raw.faces), None
        shape = p.createCollisionShape(
            p.GEOM_MESH,
            vertices=vertices.tolist(),
            indices=faces.reshape(-1).tolist(),
            flags=p.GEOM_FORCE_CONCAVE_TRIMESH,
            physicsClientId=client,
        )
    body = p.createMultiBody(0, shape, physicsClientId=client)
    return vertices, faces, inside, body


@pytest.mark.parametrize(
    ("name", "target", "least"),
    [("panda", "box", 0.985), ("panda", "mesh", 0.97), ("pr2", "box", 0.985)],
)
def test_pybullet_contacts_agree_with_the_exact_hulls(hands, tmp_path, name, target, least):
    """1,000 seeded poses of the hand at 5 cm opening (no sweep, no clearance) around the
    target: fcl's verdict on the hand model's hulls against pybullet's contact query on the
    loaded URDF at the same joint state. Measured (seed 31): panda/box 995 agree (5 contacts
    only pybullet sees, d down to -0.34 mm), panda/mesh 979 (21, d down to -1.93 mm), pr2/box
    989 (7 pybullet-only down to -0.78 mm; 4 fcl-only, d up to +0.59 mm: its fingertip boxes
    in Bullet's box-box edge case); of the 1,000 poses about 50 lie within the band."""
    base, files, hand = hands[name]
    gripper = base.model_copy(update={"approach_distance": 0.0, "clearance": 0.0})
    width = 0.04  # opened to 0.04 + pregrasp_gap
    opening = min(width + gripper.hand.pregrasp_gap, hand.opening_range[1])
    s = float(hand.state_for_width(np.array([opening]))[0])
    swept = sweep_hand(hand, np.array([width]), gripper)

    rng = np.random.default_rng(31)
    n = 1000
    frames = np.tile(np.eye(4), (n, 1, 1))  # T_target_grasp
    frames[:, :3, :3] = Rotation.random(n, random_state=rng).as_matrix()
    frames[:, :3, 3] = rng.uniform(-0.09, 0.09, (n, 3))

    p = pybullet
    client = p.connect(p.DIRECT)
    try:
        vertices, faces, inside, body = _target(client, target)
        exact = mesh_collisions(vertices, faces, frames[None], swept, inside=inside)[0]
        urdf = write_hand_urdf(hand, files, tmp_path, AUDIT)
        loaded = load_hand(p, client, urdf, np.eye(4))
        set_opening(p, client, hand, loaded, s)
        T_tool_palm = hand.T_tool_links(np.array([s]))[0, 0]
        distance = np.full(n, np.inf)  # pybullet's closest distance, within 5 mm
        for k, T_target_grasp in enumerate(frames):
            T = T_target_grasp @ T_tool_palm
            p.resetBasePositionAndOrientation(
                loaded.body, T[:3, 3].tolist(), xyzw_from_matrix(T[:3, :3]), physicsClientId=client
            )
            points = p.getClosestPoints(loaded.body, body, 0.005, physicsClientId=client)
            distance[k] = min((point[8] for point in points), default=np.inf)
    finally:
        p.disconnect(physicsClientId=client)
    touching = distance < 0.0
    apart = exact != touching
    assert 0.3 < exact.mean() < 0.7  # the poses test both verdicts
    assert 1.0 - apart.mean() >= least, (apart.sum(), np.sort(distance[apart]))
    assert (np.abs(distance[apart]) < BAND).all(), np.sort(distance[apart])


def test_the_written_urdf_is_the_hand_model(hands, tmp_path):
    """Link poses of the loaded URDF at an opening equal the model's T_palm_link; the palm is
    the base; each finger's links are found; a mesh the files lack is refused by name."""
    p = pybullet
    for name, (_, files, hand) in hands.items():
        urdf = write_hand_urdf(hand, files, tmp_path / name, AUDIT)
        client = p.connect(p.DIRECT)
        try:
            loaded = load_hand(p, client, urdf, np.eye(4))
            set_opening(p, client, hand, loaded, 0.6)
            expected = hand.link_poses(np.array([0.6]))[0]
            indices = {
                p.getJointInfo(loaded.body, j, physicsClientId=client)[12].decode(): j
                for j in range(p.getNumJoints(loaded.body, physicsClientId=client))
            }
            for k, link in enumerate(hand.links[1:], start=1):
                state = p.getLinkState(
                    loaded.body, indices[link], computeForwardKinematics=1, physicsClientId=client
                )
                R = np.reshape(p.getMatrixFromQuaternion(state[5]), (3, 3))
                assert np.allclose(state[4], expected[k, :3, 3], atol=1e-6), (name, link)
                assert np.allclose(R, expected[k, :3, :3], atol=1e-6), (name, link)
            assert set(loaded.joints) == set(hand.drive) | set(hand.mimic)
            for finger, links in zip(hand.fingers, loaded.fingers, strict=True):
                assert {indices[hand.links[k]] for k in finger} == set(links)
        finally:
            p.disconnect(physicsClientId=client)
    _, files, hand = hands["panda"]
    broken = files.model_copy(update={"meshes": {**files.meshes, hand_mesh(hand): b""}})
    with pytest.raises(ValueError, match="finger.obj"):
        write_hand_urdf(hand, broken, tmp_path / "broken", AUDIT)
    assert pickle.loads(pickle.dumps(files)) == files  # it travels to audit workers


def hand_mesh(hand) -> str:
    return next(g.filename for g in hand.description.links["panda_leftfinger"])


def grasp(centre, closing=(1.0, 0.0, 0.0), approach=(0.0, 0.0, -1.0)) -> np.ndarray:
    """T_world_grasp: x the closing axis, z the approach direction."""
    x, z = np.asarray(closing, float), np.asarray(approach, float)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, centre
    return T


def test_the_panda_hand_lifts_a_cube_and_misses_beside_it(hands):
    """A 5 cm cube on the table, gripped across two opposite faces from above: lifted by both
    fingers, the pre-grasp opening 6 cm (width + pregrasp_gap); the same grasp 10 cm beside
    the cube closes on air; one whose fingers land on the cube's top face does not lift."""
    gripper, files, hand = hands["panda"]
    cube = trimesh.creation.box((0.05, 0.05, 0.05))
    T_object = np.eye(4)
    T_object[2, 3] = 0.025
    with LiftSimulator(
        [np.asarray(cube.vertices)], gripper, TableConfig(), AUDIT, hand=hand, hand_files=files
    ) as simulator:
        held = simulator.run(T_object, grasp((0, 0, 0.025)), width=0.05)
        beside = simulator.run(T_object, grasp((0.1, 0, 0.025)), width=0.05)
        on_top = simulator.run(T_object, grasp((0.06, 0, 0.025)), width=0.05)
        with pytest.raises(ValueError, match="width"):
            simulator.run(T_object, grasp((0, 0, 0.025)))
    assert held.success and not held.approach_contact, held
    assert held.rise == pytest.approx(AUDIT.lift_height, abs=0.01) and held.turn_deg < 2
    assert beside.outcome == "not_lifted" and abs(beside.rise) < 1e-3, beside
    assert not on_top.success and on_top.approach_contact, on_top


def _hand_store(url: str, gripper: GripperConfig) -> None:
    """One catalogue object annotated and rendered with ``gripper`` (small_config else)."""
    from gpnet_datagen.render import render_views
    from gpnet_datagen.storage.writer import create_store, write_object
    from gpnet_datagen.workers import annotate_object

    base = small_config()
    config = base.model_copy(
        update={"annotation": base.annotation.model_copy(update={"gripper": gripper})}
    )
    store = create_store(url, config, 0)
    record = annotate_object(catalogue_urdf(3), config.annotation, 0)
    write_object(store, record, render_views(record, config.cameras, config.render, 0, 0.0))


def test_audit_of_a_panda_store_uses_the_hand(tmp_path, capsys):
    """``datagen audit`` of a store labelled with ``gripper: panda`` (its URDF's sha256
    recorded, as a run records it) replays its rows with the hand: positives lift, a colliding
    negative meets the object or table at the pre-grasp. A store that names another URDF is
    refused, saying so."""
    gripper, _ = resolve_gripper(GripperConfig.model_validate("panda"))
    url = str(tmp_path / "panda.zarr")
    _hand_store(url, gripper)
    out = tmp_path / "audit.json"
    assert main(["audit", url, "--sample", "6", "-q", "--out", str(out)]) == 0
    capsys.readouterr()
    report = AuditReport.model_validate(json.loads(out.read_text()))
    outcomes = {s.stratum: s.outcomes for s in report.strata}
    assert outcomes["positive"].get("lifted", 0) >= 2, outcomes
    # the hand's pre-grasp meets what the labels' swept hand met (one of the two here; a row
    # blocked only along its approach can still lift, as with the boxes)
    assert outcomes["colliding_negative"].get("pregrasp_contact", 0) >= 1, outcomes

    other = gripper.hand.model_copy(update={"urdf_sha256": "0" * 64})
    with pytest.raises(ValueError, match="another description"):
        hand_files_for(gripper.model_copy(update={"hand": other}), "store.zarr")
    wrong = str(tmp_path / "wrong.zarr")
    _hand_store(wrong, gripper.model_copy(update={"hand": other}))
    assert main(["audit", wrong, "--sample", "3", "-q"]) == 1
    assert "another description" in capsys.readouterr().err
