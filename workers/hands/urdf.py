"""A robot description (URDF) read into plain records: links with their collision geometry,
joints with their origins, axes, limits and mimics (SPEC §12).

Only what a gripper needs is read: ``<collision>`` elements (box, cylinder, sphere, mesh with
its scale) and joints of type fixed, prismatic, revolute and continuous. Transforms are 4 × 4
float64, metres; a joint's origin is ``T_parent_joint``, a collision element's origin is
``T_link_element``.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation


class DescriptionError(ValueError):
    """A robot description that cannot be used, with what is wrong in words."""


@dataclass(frozen=True)
class Geometry:
    """One collision element of a link.

    kind : "box" (size: x, y, z extents), "cylinder" (size: radius, length along z), "sphere"
    (size: radius) or "mesh" (filename as the URDF writes it, size: scale x, y, z)
    origin : (4, 4) T_link_element
    """

    kind: str
    size: tuple[float, ...]
    origin: np.ndarray
    filename: str = ""


@dataclass(frozen=True)
class Joint:
    """One joint; ``origin`` (4, 4) is T_parent_child at joint value 0, ``axis`` (3,) a unit
    vector in the child frame; ``mimic`` is (master joint, multiplier, offset) or None."""

    name: str
    kind: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray
    lower: float
    upper: float
    mimic: tuple[str, float, float] | None = None


@dataclass(frozen=True)
class Description:
    """A parsed URDF: ``links`` maps a link's name to its collision elements (possibly none),
    ``joints`` maps a joint's name to it, in the file's order."""

    name: str
    links: dict[str, list[Geometry]]
    joints: dict[str, Joint] = field(default_factory=dict)

    def children(self, link: str) -> list[Joint]:
        """The joints whose parent is ``link``, in the file's order."""
        return [j for j in self.joints.values() if j.parent == link]

    def parent_joint(self, link: str) -> Joint | None:
        """The joint whose child is ``link`` (None for the root)."""
        return next((j for j in self.joints.values() if j.child == link), None)

    def subtree(self, link: str) -> list[str]:
        """``link`` and every link below it, parents before children."""
        out, stack = [], [link]
        while stack:
            name = stack.pop(0)
            out.append(name)
            stack.extend(j.child for j in self.children(name))
        return out


def transform(xyz: np.ndarray, rpy: np.ndarray) -> np.ndarray:
    """T (4, 4) of a URDF origin: translation ``xyz``, rotation fixed-axis roll, pitch, yaw."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()
    T[:3, 3] = xyz
    return T


def _floats(text: str | None, count: int, what: str, default: str) -> np.ndarray:
    values = (text if text is not None else default).split()
    try:
        out = np.array([float(v) for v in values], dtype=np.float64)
    except ValueError:
        raise DescriptionError(f"{what}: {text!r} is not {count} numbers") from None
    if len(out) != count or not np.isfinite(out).all():
        raise DescriptionError(f"{what}: {text!r} is not {count} finite numbers")
    return out


def _origin(element: ET.Element | None, what: str) -> np.ndarray:
    if element is None:
        return np.eye(4)
    xyz = _floats(element.get("xyz"), 3, f"{what} origin xyz", "0 0 0")
    rpy = _floats(element.get("rpy"), 3, f"{what} origin rpy", "0 0 0")
    return transform(xyz, rpy)


def _geometry(collision: ET.Element, link: str) -> Geometry:
    what = f"link {link!r} collision"
    origin = _origin(collision.find("origin"), what)
    geometry = collision.find("geometry")
    shape = None if geometry is None else next(iter(geometry), None)
    if shape is None:
        raise DescriptionError(f"{what}: no geometry")
    if shape.tag == "box":
        size = _floats(shape.get("size"), 3, f"{what} box size", "")
        if (size <= 0).any():
            raise DescriptionError(f"{what}: box size {shape.get('size')!r} is not positive")
        return Geometry("box", tuple(size), origin)
    if shape.tag == "cylinder":
        radius = _floats(shape.get("radius"), 1, f"{what} cylinder radius", "")[0]
        length = _floats(shape.get("length"), 1, f"{what} cylinder length", "")[0]
        return Geometry("cylinder", (radius, length), origin)
    if shape.tag == "sphere":
        radius = _floats(shape.get("radius"), 1, f"{what} sphere radius", "")[0]
        return Geometry("sphere", (radius,), origin)
    if shape.tag == "mesh":
        filename = shape.get("filename") or ""
        if not filename:
            raise DescriptionError(f"{what}: a mesh without a filename")
        scale = _floats(shape.get("scale"), 3, f"{what} mesh scale", "1 1 1")
        return Geometry("mesh", tuple(scale), origin, filename)
    raise DescriptionError(f"{what}: geometry <{shape.tag}> is not box, cylinder, sphere or mesh")


def _joint(element: ET.Element) -> Joint:
    name = element.get("name") or ""
    kind = element.get("type") or ""
    what = f"joint {name!r}"
    if kind not in ("fixed", "prismatic", "revolute", "continuous", "floating", "planar"):
        raise DescriptionError(f"{what}: unknown type {kind!r}")
    parent, child = element.find("parent"), element.find("child")
    if parent is None or child is None or not parent.get("link") or not child.get("link"):
        raise DescriptionError(f"{what}: needs a parent and a child link")
    axis = _floats(
        None if element.find("axis") is None else element.find("axis").get("xyz"),  # type: ignore[union-attr]
        3,
        f"{what} axis",
        "1 0 0",
    )
    norm = np.linalg.norm(axis)
    if kind in ("prismatic", "revolute", "continuous") and norm < 1e-9:
        raise DescriptionError(f"{what}: a {kind} joint with a zero axis")
    axis = axis / norm if norm > 1e-9 else axis
    limit = element.find("limit")
    lower, upper = -np.inf, np.inf
    if kind in ("prismatic", "revolute"):
        if limit is None:
            raise DescriptionError(f"{what}: a {kind} joint needs <limit lower= upper=>")
        lower = float(_floats(limit.get("lower"), 1, f"{what} lower limit", "0")[0])
        upper = float(_floats(limit.get("upper"), 1, f"{what} upper limit", "0")[0])
        if upper < lower:
            raise DescriptionError(f"{what}: upper limit {upper} below lower {lower}")
    mimic = None
    if (m := element.find("mimic")) is not None:
        multiplier = float(_floats(m.get("multiplier"), 1, f"{what} mimic", "1")[0])
        offset = float(_floats(m.get("offset"), 1, f"{what} mimic", "0")[0])
        mimic = (m.get("joint") or "", multiplier, offset)
    return Joint(
        name,
        kind,
        parent.get("link", ""),
        child.get("link", ""),
        _origin(element.find("origin"), what),
        axis,
        lower,
        upper,
        mimic,
    )


def parse_urdf(text: str | bytes, where: str = "the URDF") -> Description:
    """The links and joints of a URDF's text; raises :class:`DescriptionError` naming
    ``where`` and what is wrong (not XML, no <robot>, a joint naming a missing link, ...)."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as err:
        raise DescriptionError(f"{where} does not parse as XML: {err}") from None
    if root.tag != "robot":
        raise DescriptionError(f"{where}: the root element is <{root.tag}>, not <robot>")
    try:
        links = {
            link.get("name", ""): [
                _geometry(c, link.get("name", "")) for c in link.findall("collision")
            ]
            for link in root.findall("link")
        }
        joints = {j.name: j for j in (_joint(e) for e in root.findall("joint"))}
    except DescriptionError as err:
        raise DescriptionError(f"{where}: {err}") from None
    for joint in joints.values():
        for end in (joint.parent, joint.child):
            if end not in links:
                raise DescriptionError(
                    f"{where}: joint {joint.name!r} names link {end!r}, not in it"
                )
        if joint.mimic is not None and joint.mimic[0] not in joints:
            raise DescriptionError(
                f"{where}: joint {joint.name!r} mimics {joint.mimic[0]!r}, not a joint of it"
            )
    return Description(root.get("name", ""), links, joints)
