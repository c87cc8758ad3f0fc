"""A gripper from a robot description (SPEC §12): its links' collision hulls, the fingers'
kinematics, the pads' distance as a function of the joints, and the tool frame.

Frames: ``T_palm_link`` places a link in the palm link's frame; the tool (grasp) frame has x
the closing axis from finger 0's pad to finger 1's, z the approach out of the palm, origin the
TCP midway between the pads at the pads' centres (SPEC §0, §5). One scalar opening state
``s`` in [0, 1] drives every finger joint from its closed to its open limit (mimic joints
follow their master); ``width(s)`` is the distance between the pads' inner faces along x.

Every collision element is kept as its convex hull, as pybullet itself does for a moving
body's mesh; a concave finger is modelled by listing several collision elements.
"""

from __future__ import annotations

import functools
import hashlib
import io
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import PurePosixPath

import numpy as np
import trimesh
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from gpnet_datagen.schemas.config import HandConfig
from gpnet_datagen.workers.hands.urdf import (
    Description,
    DescriptionError,
    Geometry,
    Joint,
    parse_urdf,
)

ReadFile = Callable[[str], bytes]  # a mesh's URDF file name -> its bytes

# Numerical settings of the opening's one-dimensional search, not of the hand: the width is
# checked for a steady opening at _SAMPLES states, and state_for_width brackets a width in a
# table of _BRACKET_SAMPLES states before regula falsi makes it exact (1e-9 m)
_SAMPLES = 201
_BRACKET_SAMPLES = 4097
# a given tool frame must agree with the one the fingers define: x within this many degrees
_TOOL_X_TOLERANCE_DEG = 10.0
_CONSTANT = 1e-9  # a link whose rotation in the tool frame moves less than this is rigid


@dataclass(frozen=True)
class HandModel:
    """The hand's geometry and kinematics as plain arrays.

    links : link names, the palm first; ``rigid`` (L, 4, 4) is T_palm_link of links that do
        not move with the fingers (identity where they do); ``chain[l]`` the joint names from
        the palm to link l, in order (empty for a rigid link)
    hulls : per collision element its link index and hull vertices (V, 3), link frame
    fingers : (2,) lists of link indices, the two fingers' links
    T_palm_tool : (4, 4) the tool axes (rotation) and, where the tool frame is given, its TCP;
        where it is derived, the TCP follows the pads (:meth:`tcp`)
    """

    label: str
    urdf_sha256: str
    description: Description
    links: tuple[str, ...]
    rigid: np.ndarray
    chain: tuple[tuple[str, ...], ...]
    hull_links: tuple[int, ...]
    hulls: tuple[np.ndarray, ...]
    fingers: tuple[tuple[int, ...], tuple[int, ...]]
    drive: dict[str, tuple[float, float]]
    mimic: dict[str, tuple[str, float, float]]
    T_palm_tool: np.ndarray
    tcp_given: bool
    pad_length: float
    flip: bool

    # ---- kinematics -------------------------------------------------------------------
    def joint_values(self, s: np.ndarray) -> dict[str, np.ndarray]:
        """Every driven joint's value (N,) at opening states ``s`` (N,)."""
        s = np.asarray(s, dtype=np.float64)
        s = 1.0 - s if self.flip else s
        values = {name: lo + s * (hi - lo) for name, (lo, hi) in self.drive.items()}
        for name, (master, multiplier, offset) in self.mimic.items():
            values[name] = multiplier * values[master] + offset
        return values

    def link_poses(self, s: np.ndarray) -> np.ndarray:
        """T_palm_link (N, L, 4, 4) at opening states ``s`` (N,)."""
        s = np.atleast_1d(np.asarray(s, dtype=np.float64))
        values = self.joint_values(s)
        out = np.broadcast_to(self.rigid, (len(s), *self.rigid.shape)).copy()
        for index, chain in enumerate(self.chain):
            if not chain:
                continue
            T = np.broadcast_to(np.eye(4), (len(s), 4, 4))
            for name in chain:
                joint = self.description.joints[name]
                T = T @ joint.origin @ _motion(joint, values.get(name))
            out[:, index] = T
        return out

    def pads(self, s: np.ndarray, T_tool_palm: np.ndarray | None = None) -> np.ndarray:
        """The pads' inner-face centres (N, 2, 3) in the tool axes (origin the palm's unless
        ``T_tool_palm`` (4, 4) is given), finger 0 then finger 1.

        A finger's pad is its collision hulls' points within ``pad_length`` of its tip along
        z; its inner face is the pad's extreme along x towards the other finger, its centre
        that face's middle in y and the pad's middle in z.
        """
        T = np.linalg.inv(self.T_palm_tool) if T_tool_palm is None else T_tool_palm
        poses = T @ self.link_poses(s)  # (N, L, 4, 4) tool axes
        out = np.zeros((poses.shape[0], 2, 3))
        for f, (links, vertices) in enumerate(self._finger_points):
            sign = 1.0 if f == 0 else -1.0
            at = poses[:, links]  # (N, V, 4, 4): each vertex's link pose
            R, t = at[..., :3, :3], at[..., :3, 3]
            points = np.einsum("nvij,vj->nvi", R, vertices) + t  # (N, V, 3)
            tip = points[..., 2].max(axis=-1, keepdims=True)
            pad = points[..., 2] >= tip - self.pad_length
            x = np.where(pad, sign * points[..., 0], -np.inf).max(axis=-1) * sign
            y_lo = np.where(pad, points[..., 1], np.inf).min(axis=-1)
            y_hi = np.where(pad, points[..., 1], -np.inf).max(axis=-1)
            out[:, f] = np.stack([x, (y_lo + y_hi) / 2.0, tip[:, 0] - self.pad_length / 2], -1)
        return out

    @functools.cached_property
    def _finger_points(self) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
        """Per finger its hulls' vertices stacked (V, 3), link frames, and each one's link."""
        out = []
        for finger in self.fingers:
            pairs = [
                (np.full(len(hull), link), hull)
                for link, hull in zip(self.hull_links, self.hulls, strict=True)
                if link in finger
            ]
            out.append(
                (np.concatenate([a for a, _ in pairs]), np.concatenate([b for _, b in pairs]))
            )
        return tuple(out)

    @functools.cached_property
    def _width_table(self) -> tuple[np.ndarray, np.ndarray]:
        """Opening states (S,) and their widths (S,), finely tabulated once."""
        grid = np.linspace(0.0, 1.0, _BRACKET_SAMPLES)
        return grid, self.width(grid)

    def width(self, s: np.ndarray) -> np.ndarray:
        """Distance between the pads' inner faces along the closing axis (N,) at ``s``."""
        pads = self.pads(s)
        return pads[:, 1, 0] - pads[:, 0, 0]

    @property
    def opening_range(self) -> tuple[float, float]:
        """Narrowest and widest pad distance the joint limits allow, m (the narrowest no
        less than 0: closed pads touch)."""
        w = self.width(np.array([0.0, 1.0]))
        return max(float(w[0]), 0.0), float(w[1])

    def state_for_width(self, widths: np.ndarray) -> np.ndarray:
        """Opening states (N,) whose pads are ``widths`` (N,) apart: a one-dimensional search
        on the pads' forward kinematics (a bracket from a fine table, then regula falsi; exact
        for prismatic fingers); widths outside the opening range are clipped to it."""
        grid, table = self._width_table
        target = np.clip(np.asarray(widths, dtype=np.float64), table[0], table[-1])
        k = np.clip(np.searchsorted(table, target), 1, len(grid) - 1)
        low, high = grid[k - 1], grid[k]
        w_low, w_high = table[k - 1], table[k]
        for _ in range(3):  # regula falsi inside the bracket: exact for prismatic fingers
            span = np.where(w_high > w_low, w_high - w_low, 1.0)
            mid = np.clip(low + (target - w_low) / span * (high - low), low, high)
            w_mid = self.width(mid)
            wider = w_mid >= target
            high, w_high = np.where(wider, mid, high), np.where(wider, w_mid, w_high)
            low, w_low = np.where(wider, low, mid), np.where(wider, w_low, w_mid)
        return np.where(np.abs(w_high - target) <= np.abs(w_low - target), high, low)

    def tcp(self, s: np.ndarray) -> np.ndarray:
        """The TCP (N, 3) in the palm frame at opening states ``s``: the given one, or the
        pads' midpoint."""
        s = np.atleast_1d(s)
        if self.tcp_given:
            return np.broadcast_to(self.T_palm_tool[:3, 3], (len(s), 3)).copy()
        R = self.T_palm_tool[:3, :3]
        mid = self.pads(s, _axes_only(R)).mean(axis=1)  # tool axes, palm origin
        return mid @ R.T

    def T_tool_links(self, s: np.ndarray) -> np.ndarray:
        """T_tool_link (N, L, 4, 4) at ``s``, the tool frame's origin at that state's TCP."""
        poses = self.link_poses(s)
        T = np.broadcast_to(self.T_palm_tool, (len(poses), 4, 4)).copy()
        T[:, :3, 3] = self.tcp(s)
        return np.linalg.inv(T)[:, None] @ poses

    def rigid_axis(self, joint: Joint) -> np.ndarray:
        """A joint's axis (3,) in the palm frame at the closed state."""
        index = self.links.index(joint.child)
        return self.link_poses(np.array([0.0]))[0, index, :3, :3] @ joint.axis

    # ---- shapes ----------------------------------------------------------------------
    def rigid_hulls(self) -> np.ndarray:
        """Per hull whether it keeps its rotation in the tool frame at every opening (H,)
        bool: the palm's, and prismatic fingers' (which only translate)."""
        poses = self.T_tool_links(np.linspace(0.0, 1.0, 9))[..., :3, :3]  # (9, L, 3, 3)
        still = np.abs(poses - poses[:1]).max(axis=(0, 2, 3)) < _CONSTANT
        return still[np.asarray(self.hull_links)]

    def identity(self) -> dict[str, object]:
        """What names this hand in a manifest."""
        return {
            "label": self.label,
            "urdf_sha256": self.urdf_sha256,
            "palm_link": self.links[0],
            "opening_range": list(self.opening_range),
        }


def _axes_only(R: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R.T
    return T


def _motion(joint: Joint, value: np.ndarray | None) -> np.ndarray:
    """The joint's motion (N, 4, 4) (or (4, 4) for a fixed one) at ``value`` (N,)."""
    if joint.kind == "fixed" or value is None:
        return np.eye(4)
    value = np.asarray(value, dtype=np.float64)
    T = np.broadcast_to(np.eye(4), (*value.shape, 4, 4)).copy()
    if joint.kind == "prismatic":
        T[..., :3, 3] = value[..., None] * joint.axis
    else:
        T[..., :3, :3] = Rotation.from_rotvec(value[..., None] * joint.axis).as_matrix()
    return T


def element_hull(element: Geometry, read: ReadFile, link: str) -> np.ndarray:
    """Hull vertices (V, 3) of one collision element in its link's frame."""
    if element.kind == "box":
        shape = trimesh.creation.box(extents=element.size)
    elif element.kind == "cylinder":
        shape = trimesh.creation.cylinder(
            radius=element.size[0], height=element.size[1], sections=32
        )
    elif element.kind == "sphere":
        shape = trimesh.creation.icosphere(subdivisions=2, radius=element.size[0])
    else:
        name = element.filename
        try:
            data = read(name)
        except (OSError, KeyError) as err:
            raise DescriptionError(f"link {link!r}: mesh {name!r} cannot be read: {err}") from None
        kind = PurePosixPath(name).suffix.lstrip(".").lower()
        try:
            shape = trimesh.load(io.BytesIO(data), file_type=kind, force="mesh", process=False)
        except Exception as err:  # noqa: BLE001 - any loader failure is the mesh's
            raise DescriptionError(f"link {link!r}: mesh {name!r} does not load: {err}") from None
        if not isinstance(shape, trimesh.Trimesh) or len(shape.vertices) < 4:
            raise DescriptionError(f"link {link!r}: mesh {name!r} holds no solid")
        shape = trimesh.Trimesh(
            shape.vertices * np.asarray(element.size), shape.faces, process=False
        )
    points = trimesh.transform_points(np.asarray(shape.vertices, dtype=np.float64), element.origin)
    try:
        hull = ConvexHull(points)
    except Exception:  # noqa: BLE001 - qhull refuses a flat or degenerate element
        raise DescriptionError(f"link {link!r}: a collision element has no volume") from None
    return points[hull.vertices]


def load_hand(config: HandConfig, urdf: bytes, read: ReadFile) -> HandModel:
    """The hand of ``config`` from the URDF's bytes; meshes come from ``read``.

    Raises :class:`DescriptionError` naming what is wrong: a URDF that does not parse, a palm
    link or finger joint not in it, a mesh that cannot be read, fingers that do not face each
    other, a given tool frame that does not match the fingers.
    """
    where = f"gripper URDF {config.label}"
    description = parse_urdf(urdf, where)
    palm = config.palm
    if palm not in description.links:
        raise DescriptionError(f"{where}: palm link {palm!r} is not in it")
    below = description.subtree(palm)
    named = config.fingers
    for name in named:
        if name not in description.joints:
            raise DescriptionError(f"{where}: finger joint {name!r} is not in it")
        joint = description.joints[name]
        if joint.child not in below:
            raise DescriptionError(f"{where}: finger joint {name!r} is not below {palm!r}")
        if joint.kind not in ("prismatic", "revolute"):
            raise DescriptionError(
                f"{where}: finger joint {name!r} is {joint.kind}, not prismatic or revolute"
            )
    drive: dict[str, tuple[float, float]] = {}
    mimic: dict[str, tuple[str, float, float]] = {}
    for name in named:
        joint = description.joints[name]
        if joint.mimic is not None and joint.mimic[0] in named:
            mimic[name] = joint.mimic
        else:
            drive[name] = (joint.lower, joint.upper)
    for joint in description.joints.values():  # joints that follow a finger joint
        if joint.mimic is not None and joint.mimic[0] in drive and joint.name not in mimic:
            if joint.child in below:
                mimic[joint.name] = joint.mimic
    moving = set(drive) | set(mimic)
    roots = [
        description.joints[n].child
        for n in moving
        if not any(
            description.joints[n].child in description.subtree(description.joints[m].child)
            for m in moving
            if m != n
        )
    ]
    roots = sorted(roots, key=lambda link: below.index(link))
    if len(roots) != 2:
        raise DescriptionError(
            f"{where}: the finger joints move {len(roots)} separate links ({', '.join(roots)});"
            " a hand needs exactly two fingers"
        )
    # links fixed behind the palm (a flange, a wrist housing) ride with it
    behind: list[tuple[str, np.ndarray]] = []
    T, link = np.eye(4), palm
    while (joint := description.parent_joint(link)) is not None and joint.kind == "fixed":
        T = T @ np.linalg.inv(joint.origin)
        link = joint.parent
        behind.append((link, T.copy()))
    links = [*below, *(name for name, _ in behind)]
    rigid = np.broadcast_to(np.eye(4), (len(links), 4, 4)).copy()
    chain: list[tuple[str, ...]] = []
    for index, name in enumerate(links):
        if index >= len(below):
            rigid[index] = behind[index - len(below)][1]
            chain.append(())
            continue
        joints, cursor = [], name
        while cursor != palm:
            joint = description.parent_joint(cursor)
            assert joint is not None
            joints.append(joint.name)
            cursor = joint.parent
        chain.append(tuple(reversed(joints)))
    hull_links, hulls = [], []
    for index, name in enumerate(links):
        for element in description.links[name]:
            hull_links.append(index)
            hulls.append(element_hull(element, read, name))
    fingers = tuple(
        tuple(i for i, name in enumerate(links) if name in description.subtree(root))
        for root in roots
    )
    for root, finger in zip(roots, fingers, strict=True):
        if not any(link in finger for link in hull_links):
            raise DescriptionError(f"{where}: finger {root!r} has no collision geometry")
    hand = HandModel(
        label=config.label,
        urdf_sha256=hashlib.sha256(urdf).hexdigest(),
        description=description,
        links=tuple(links),
        rigid=rigid,
        chain=tuple(chain),
        hull_links=tuple(hull_links),
        hulls=tuple(hulls),
        fingers=(fingers[0], fingers[1]),
        drive=drive,
        mimic=mimic,
        T_palm_tool=np.eye(4),
        tcp_given=False,
        pad_length=config.pad_length,
        flip=False,
    )
    return _with_tool_frame(hand, config, where)


def _with_tool_frame(hand: HandModel, config: HandConfig, where: str) -> HandModel:
    """The hand with its tool frame set (given, or derived from the open fingers) and its
    opening direction fixed so that ``width`` grows with ``s``; checks both."""
    from dataclasses import replace

    # derived axes: x along the chord between the open fingers' centroids, z from the palm's
    # origin towards them
    poses = hand.link_poses(np.array([0.0, 1.0]))
    centroids = np.zeros((2, 2, 3))
    for f, finger in enumerate(hand.fingers):
        points = [
            trimesh.transform_points(hull, poses[k, link])
            for k in range(2)
            for link, hull in zip(hand.hull_links, hand.hulls, strict=True)
            if link in finger
        ]
        half = len(points) // 2
        centroids[0, f] = np.concatenate(points[:half]).mean(axis=0)
        centroids[1, f] = np.concatenate(points[half:]).mean(axis=0)
    # x along the fingers' relative motion from closed to open (a prismatic axis, or the
    # revolute fingers' chord); z from the palm's origin towards the open fingers, square to x
    # (and, for revolute fingers, square to their joint axis as well)
    motion = (centroids[1, 1] - centroids[1, 0]) - (centroids[0, 1] - centroids[0, 0])
    if np.linalg.norm(motion) < 1e-6:
        raise DescriptionError(f"{where}: the finger joints do not move the fingers apart")
    x = motion / np.linalg.norm(motion)
    if np.dot(centroids[1, 1] - centroids[1, 0], x) < 0:
        x = -x
    out = centroids[1].mean(axis=0)
    z = out - np.dot(out, x) * x
    if np.linalg.norm(z) < 1e-6:
        raise DescriptionError(
            f"{where}: the fingers lie beside the palm's origin, not ahead of it"
        )
    z /= np.linalg.norm(z)
    revolute = [
        hand.description.joints[n]
        for n in hand.drive
        if hand.description.joints[n].kind == "revolute"
    ]
    if revolute:
        axis = hand.rigid_axis(revolute[0])
        normal = np.cross(axis, x)
        if np.linalg.norm(normal) > 0.5:
            z = np.sign(np.dot(normal, z)) * normal / np.linalg.norm(normal)
    R = np.stack([x, np.cross(z, x), z], axis=1)
    T = np.eye(4)
    T[:3, :3] = R
    given = config.tool_frame is not None
    if config.tool_frame is not None:
        T_given = np.eye(4)
        T_given[:3, :3] = Rotation.from_euler("xyz", config.tool_frame.rpy).as_matrix()
        T_given[:3, 3] = config.tool_frame.xyz
        turn = np.degrees(np.arccos(np.clip(abs(np.dot(T_given[:3, 0], x)), -1.0, 1.0)))
        if turn > _TOOL_X_TOLERANCE_DEG:
            raise DescriptionError(
                f"{where}: the tool frame's x is {turn:.0f} degrees from the line between the "
                "fingers; x must be the closing axis"
            )
        if np.dot(T_given[:3, 2], z) <= 0.5:
            raise DescriptionError(f"{where}: the tool frame's z does not point out of the palm")
        T = T_given
    hand = replace(hand, T_palm_tool=T, tcp_given=given)
    w = hand.width(np.array([0.0, 1.0]))
    if w[0] > w[1]:
        hand = replace(hand, flip=True)
        w = w[::-1]
    table = hand.width(np.linspace(0.0, 1.0, _SAMPLES))
    if w[1] <= 0 or np.any(np.diff(table) < -1e-9):
        raise DescriptionError(
            f"{where}: the pads' distance ({w[0]:.4f} to {w[1]:.4f} m over the joint range) "
            "does not open steadily with the finger joints"
        )
    if given:
        mid = hand.pads(np.array([1.0])).mean(axis=1)[0]  # tool frame, at the given TCP
        if np.linalg.norm(mid) > max(hand.pad_length, 0.01):
            raise DescriptionError(
                f"{where}: the tool frame's TCP is {np.linalg.norm(mid) * 1000:.0f} mm from the "
                "open pads' midpoint"
            )
    return hand
