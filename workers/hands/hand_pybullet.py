"""A robot description's hand (SPEC §12) as a pybullet body: a hand-only URDF and its motors.

The URDF written here has the palm link as its root (the base), the hand's links below it with
their own collision elements (boxes, cylinders and spheres as given; meshes from the
:class:`workers.hands.hand_source.HandFiles` bytes, written beside the URDF under their own file
names, so that pybullet reads the original meshes and makes its own hulls of them), and the
links fixed behind the palm (a flange, a wrist) attached to it by fixed joints at
``HandModel.rigid``'s T_palm_link. Joint origins, axes and limits are the description's; a
joint that neither drives a finger nor follows one is written fixed at 0, where the hand model
holds it. Pybullet ignores ``<mimic>``, so every moving joint gets its own motor, its target
from ``HandModel.joint_values(s)``.

Frames: the base frame is the palm link's (its inertial origin is put there too, so that
pybullet's base pose is the palm's); tool frame as in :mod:`workers.hands.hand` (x closing, z the
approach, origin the TCP).
"""

from __future__ import annotations

import posixpath
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from gpnet_datagen.schemas.audit import AuditConfig
from gpnet_datagen.workers.frames import xyzw_from_matrix
from gpnet_datagen.workers.hands.hand import HandModel
from gpnet_datagen.workers.hands.hand_source import HandFiles
from gpnet_datagen.workers.hands.urdf import DescriptionError, Geometry

_TOKEN_MASS = 1e-3  # kg: a link without collision geometry (pybullet wants a mass per link)
_TOKEN_SIZE = 0.01  # m: the cube whose inertia such a link gets


@dataclass(frozen=True)
class HandURDF:
    """A written hand-only URDF.

    path : the URDF file (its meshes lie beside it)
    fingers : (2,) the names of finger 0's and finger 1's links (each finger's whole subtree)
    moving : the joints that move (driven or mimic) in the description's order; each gets a
        motor
    """

    path: Path
    fingers: tuple[tuple[str, ...], tuple[str, ...]]
    moving: tuple[str, ...]


@dataclass(frozen=True)
class HandBody:
    """A hand loaded into one pybullet client.

    body : its body id
    joints : moving joint name -> pybullet joint index
    fingers : (2,) pybullet link indices of finger 0's and finger 1's subtrees
    """

    body: int
    joints: dict[str, int]
    fingers: tuple[tuple[int, ...], tuple[int, ...]]


def write_hand_urdf(
    hand: HandModel, files: HandFiles, folder: Path, config: AuditConfig
) -> HandURDF:
    """Write ``hand`` as a hand-only URDF (``folder/hand.urdf``) with its meshes beside it.

    Masses: the palm and the links rigid with it share ``config.gripper_mass``, each finger's
    links share ``config.finger_mass`` (evenly over the links with collision geometry; one
    without gets a token gram). Joint limits carry ``config.grip_force`` as effort and
    ``config.speed`` as velocity. Raises :class:`DescriptionError` for a mesh whose bytes
    ``files`` lacks.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    description = hand.description
    meshes = _write_meshes(hand, files, folder)
    masses = _masses(hand, config)
    robot = ET.Element("robot", name="hand")
    for index, name in enumerate(hand.links):
        hulls = [h for k, h in zip(hand.hull_links, hand.hulls, strict=True) if k == index]
        link = ET.SubElement(robot, "link", name=name)
        _inertial(link, hulls, masses[index], at_origin=index == 0)
        for element in description.links[name]:
            _collision(link, element, meshes)
    moving = set(hand.drive) | set(hand.mimic)
    below = set(description.subtree(hand.links[0]))
    for index, name in enumerate(hand.links[1:], start=1):
        joint = description.parent_joint(name)
        if name in below and joint is not None:
            kind = joint.kind if joint.name in moving else "fixed"
            written = _joint(robot, joint.name, kind, joint.parent, name, joint.origin)
            if kind != "fixed":
                ET.SubElement(written, "axis", xyz=_text(joint.axis))
                names = ("effort", "velocity", "lower", "upper")
                limits = (config.grip_force, config.speed, joint.lower, joint.upper)
                if joint.kind == "continuous":  # no position limits
                    names, limits = names[:2], limits[:2]
                ET.SubElement(
                    written, "limit", {k: _number(v) for k, v in zip(names, limits, strict=True)}
                )
        else:  # fixed behind the palm, where the hand model holds it
            _joint(robot, f"palm-to-{name}", "fixed", hand.links[0], name, hand.rigid[index])
    ET.indent(robot)
    path = folder / "hand.urdf"
    path.write_bytes(ET.tostring(robot, encoding="utf-8", xml_declaration=True))
    fingers = tuple(tuple(hand.links[k] for k in finger) for finger in hand.fingers)
    return HandURDF(
        path, (fingers[0], fingers[1]), tuple(n for n in description.joints if n in moving)
    )


def _write_meshes(hand: HandModel, files: HandFiles, folder: Path) -> dict[str, str]:
    """Write every mesh the hand's links use into ``folder``: URDF file name -> written name
    (its own base name, numbered where two meshes share one)."""
    out: dict[str, str] = {}
    for name in hand.links:
        for element in hand.description.links[name]:
            if element.kind != "mesh" or element.filename in out:
                continue
            data = files.meshes.get(element.filename, b"")
            if not data:
                raise DescriptionError(
                    f"link {name!r}: mesh {element.filename!r} cannot be read or is empty"
                )
            base = posixpath.basename(element.filename.replace("\\", "/")) or "mesh"
            written = base if base not in out.values() else f"{len(out)}-{base}"
            (folder / written).write_bytes(data)
            out[element.filename] = written
    return out


def _masses(hand: HandModel, config: AuditConfig) -> np.ndarray:
    """Mass per link (L,) kg: the rigid links share the gripper's, each finger its own."""
    solid = np.zeros(len(hand.links), dtype=bool)
    solid[list(hand.hull_links)] = True
    in_fingers = set(hand.fingers[0] + hand.fingers[1])
    groups = (
        ([k for k in range(len(hand.links)) if k not in in_fingers], config.gripper_mass),
        (list(hand.fingers[0]), config.finger_mass),
        (list(hand.fingers[1]), config.finger_mass),
    )
    masses = np.full(len(hand.links), _TOKEN_MASS)
    for group, total in groups:
        shared = [k for k in group if solid[k]]
        masses[shared] = total / max(1, len(shared))
    return masses


def _inertial(link: ET.Element, hulls: list[np.ndarray], mass: float, at_origin: bool) -> None:
    """A solid box over the link's hulls (V, 3) (link frame) of ``mass``; at the box's centre,
    or for the base at the link's origin (so that pybullet's base pose is the palm link's), the
    inertia moved there by the parallel axis theorem and kept diagonal (pybullet would turn a
    base whose inertia is not diagonal)."""
    if hulls:
        points = np.concatenate(hulls)
        low, high = points.min(axis=0), points.max(axis=0)
    else:
        low, high = np.full(3, -_TOKEN_SIZE / 2), np.full(3, _TOKEN_SIZE / 2)
    middle, extent = 0.5 * (low + high), np.maximum(high - low, 1e-4)
    squares = extent**2
    inertia = mass / 12.0 * (squares.sum() - squares)
    centre = np.zeros(3) if at_origin else middle
    offset = middle - centre
    inertia = inertia + mass * (offset @ offset - offset**2)
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "origin", xyz=_text(centre), rpy="0 0 0")
    ET.SubElement(inertial, "mass", value=_number(mass))
    moments = {k: _number(v) for k, v in zip(("ixx", "iyy", "izz"), inertia, strict=True)}
    ET.SubElement(inertial, "inertia", {**moments, "ixy": "0", "ixz": "0", "iyz": "0"})


def _collision(link: ET.Element, element: Geometry, meshes: dict[str, str]) -> None:
    collision = ET.SubElement(link, "collision")
    ET.SubElement(collision, "origin", _origin(element.origin))
    geometry = ET.SubElement(collision, "geometry")
    if element.kind == "box":
        ET.SubElement(geometry, "box", size=_text(element.size))
    elif element.kind == "cylinder":
        radius, length = element.size
        ET.SubElement(geometry, "cylinder", radius=_number(radius), length=_number(length))
    elif element.kind == "sphere":
        ET.SubElement(geometry, "sphere", radius=_number(element.size[0]))
    else:
        ET.SubElement(
            geometry, "mesh", filename=meshes[element.filename], scale=_text(element.size)
        )


def _joint(
    robot: ET.Element, name: str, kind: str, parent: str, child: str, T_parent_child: np.ndarray
) -> ET.Element:
    element = ET.SubElement(robot, "joint", name=name, type=kind)
    ET.SubElement(element, "parent", link=parent)
    ET.SubElement(element, "child", link=child)
    ET.SubElement(element, "origin", _origin(T_parent_child))
    return element


def _origin(T: np.ndarray) -> dict[str, str]:
    """A URDF origin's attributes of T (4, 4): xyz and fixed-axis roll, pitch, yaw."""
    return {"xyz": _text(T[:3, 3]), "rpy": _text(Rotation.from_matrix(T[:3, :3]).as_euler("xyz"))}


def _text(values: Any) -> str:
    return " ".join(_number(v) for v in values)


def _number(value: Any) -> str:
    return repr(float(value))


# ---- in a pybullet client ---------------------------------------------------------------


def load_hand(p: Any, client: int, urdf: HandURDF, T_world_palm: np.ndarray) -> HandBody:
    """Load the written hand with its palm at T_world_palm (4, 4); its body, moving joints'
    indices and fingers' link indices (looked up by name: pybullet orders links its own way)."""
    body = p.loadURDF(
        str(urdf.path),
        T_world_palm[:3, 3].tolist(),
        xyzw_from_matrix(T_world_palm[:3, :3]),
        flags=p.URDF_USE_INERTIA_FROM_FILE,
        physicsClientId=client,
    )
    joints, links = {}, {}
    for index in range(p.getNumJoints(body, physicsClientId=client)):
        info = p.getJointInfo(body, index, physicsClientId=client)
        joints[info[1].decode()] = index
        links[info[12].decode()] = index
    fingers = tuple(tuple(sorted(links[name] for name in finger)) for finger in urdf.fingers)
    return HandBody(
        int(body), {name: joints[name] for name in urdf.moving}, (fingers[0], fingers[1])
    )


def set_opening(p: Any, client: int, hand: HandModel, body: HandBody, s: float) -> None:
    """Put every moving joint where opening state ``s`` holds it (no motion)."""
    values = hand.joint_values(np.array([s]))
    for name, index in body.joints.items():
        p.resetJointState(body.body, index, float(values[name][0]), physicsClientId=client)


def drive_fingers(
    p: Any,
    client: int,
    hand: HandModel,
    body: HandBody,
    s_to: float,
    force: float,
    s_from: float | None = None,
    speed: float | None = None,
) -> float:
    """Drive every moving joint towards opening state ``s_to`` under position control; returns
    the seconds the pads need at ``speed`` (m/s each) from ``s_from`` (0 without both).

    Each joint's force limit is ``force`` (N) for a prismatic joint and ``force`` times the
    lever from its axis to its finger's pad for a revolute one (N m), so each pad presses with
    about ``force``; with ``speed`` and ``s_from``, each joint's speed limit makes every joint
    arrive together, after each pad travelled half the change of width.
    """
    target = hand.joint_values(np.array([s_to]))
    start = hand.joint_values(np.array([s_from])) if s_from is not None else None
    seconds = 0.0
    if speed is not None and s_from is not None:
        seconds = 0.5 * abs(float(np.diff(hand.width(np.array([s_from, s_to])))[0])) / speed
    levers = _levers(hand, s_to if s_from is None else s_from)
    for name, index in body.joints.items():
        limits: dict[str, float] = {}
        if start is not None and seconds > 0:
            travel = abs(float(target[name][0] - start[name][0]))
            limits["maxVelocity"] = max(travel / seconds, 1e-6)
        p.setJointMotorControl2(
            body.body,
            index,
            p.POSITION_CONTROL,
            targetPosition=float(target[name][0]),
            force=force * levers[name],
            physicsClientId=client,
            **limits,
        )
    return seconds


def _levers(hand: HandModel, s: float) -> dict[str, float]:
    """Per moving joint: 1 for a prismatic joint, for a revolute one the distance (m) from its
    axis to its finger's pad centre at opening state ``s``."""
    poses = hand.link_poses(np.array([s]))[0]  # T_palm_link (L, 4, 4)
    R = hand.T_palm_tool[:3, :3]
    axes_only = np.eye(4)
    axes_only[:3, :3] = R.T
    pads = hand.pads(np.array([s]), axes_only)[0] @ R.T  # (2, 3) palm frame
    out = {}
    for name in (*hand.drive, *hand.mimic):
        joint = hand.description.joints[name]
        if joint.kind != "revolute":
            out[name] = 1.0
            continue
        child = hand.links.index(joint.child)
        finger = 0 if child in hand.fingers[0] else 1
        origin, axis = poses[child, :3, 3], poses[child, :3, :3] @ joint.axis
        arm = pads[finger] - origin
        out[name] = float(np.linalg.norm(arm - (arm @ axis) * axis))
    return out
