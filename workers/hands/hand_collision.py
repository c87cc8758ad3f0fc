"""Collisions of a robot description's hand (SPEC §12), swept along the approach (SPEC §5).

The sweep is exact: each collision element is a convex hull, and a convex body translated
along a line sweeps the convex hull of its start and end, so every element at a grasp's
opening becomes one convex body covering its whole approach (no sampled poses, no gap between
them). ``gripper.clearance`` grows each body by a cube of that half-size, as the box model's
boxes are grown on every side.

An element that only translates in the grasp frame as the hand opens (the palm, a prismatic
finger) is swept once and placed per grasp; an element that turns (a revolute finger) is
swept once per millimetre of opening, rounded up (the fingers open at most 1 mm more than the
grasp's width plus clearance). Grasp frame: origin at the grasp centre, x closing, z approach.
"""

from __future__ import annotations

from dataclasses import dataclass

import fcl
import numpy as np
import trimesh
from scipy.spatial import ConvexHull

from gpnet_datagen.schemas.config import GripperConfig
from gpnet_datagen.workers.hands.hand import HandModel

_CUBE = np.array([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)], dtype=np.float64) * 2 - 1


@dataclass(frozen=True)
class SweptHand:
    """The swept hand at G grasps' openings.

    shapes : per element its convex bodies, each (vertices (V, 3), faces (F, 3)), grasp frame
    shape_index : (E, G) int, which body of element e grasp g uses
    offsets : (E, G, 3) float64, translation of that body for grasp g, grasp frame
    """

    shapes: tuple[tuple[tuple[np.ndarray, np.ndarray], ...], ...]
    shape_index: np.ndarray
    offsets: np.ndarray

    @property
    def num_grasps(self) -> int:
        return self.shape_index.shape[1]

    def subset(self, grasps: np.ndarray) -> SweptHand:
        """The same hand at the grasps ``grasps`` (indices or mask) only."""
        return SweptHand(self.shapes, self.shape_index[:, grasps], self.offsets[:, grasps])

    def spheres(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounding spheres per element and grasp: centres (E, G, 3) grasp frame, radii (E, G)."""
        centres = np.zeros(self.offsets.shape)
        radii = np.zeros(self.shape_index.shape)
        for e, bodies in enumerate(self.shapes):
            c = np.array([v.mean(axis=0) for v, _ in bodies])
            r = np.array([np.linalg.norm(v - v.mean(axis=0), axis=-1).max() for v, _ in bodies])
            centres[e] = c[self.shape_index[e]] + self.offsets[e]
            radii[e] = r[self.shape_index[e]]
        return centres, radii

    def reach(self) -> float:
        """The farthest any swept body reaches from the grasp centre, m."""
        centres, radii = self.spheres()
        return float((np.linalg.norm(centres, axis=-1) + radii).max(initial=0.0))


def _swept_body(
    points: np.ndarray, sweep: float, clearance: float
) -> tuple[np.ndarray, np.ndarray]:
    """The convex hull (vertices, faces) of ``points`` (V, 3) and their copy ``sweep`` back
    along -z, grown by a cube of half-size ``clearance``."""
    points = np.concatenate([points, points - [0.0, 0.0, sweep]])
    if clearance > 0:
        points = (points[:, None] + clearance * _CUBE).reshape(-1, 3)
    hull = ConvexHull(points)
    used = np.unique(hull.simplices)
    remap = np.full(len(points), -1)
    remap[used] = np.arange(len(used))
    faces = remap[hull.simplices]
    # outward winding: qhull's facet normals give the side
    normals = np.cross(
        points[hull.simplices[:, 1]] - points[hull.simplices[:, 0]],
        points[hull.simplices[:, 2]] - points[hull.simplices[:, 0]],
    )
    flip = np.einsum("ij,ij->i", normals, hull.equations[:, :3]) < 0
    faces[flip] = faces[flip][:, ::-1]
    return points[used], faces


def sweep_hand(
    hand: HandModel,
    widths: np.ndarray,
    gripper: GripperConfig,
    wrist_size: tuple[float, float, float] | None = None,
) -> SweptHand:
    """The hand opened to each grasp's ``widths`` (G,) plus twice ``gripper.clearance`` plus
    the hand's ``pregrasp_gap`` (at most its widest), swept ``gripper.approach_distance``
    back along the approach and grown by the clearance. With ``wrist_size`` and no link
    fixed behind the palm, the wrist proxy of SPEC §10 (a box of that size right behind the
    palm's hulls) rides with the palm."""
    widths = np.asarray(widths, dtype=np.float64)
    clearance, sweep = gripper.clearance, gripper.approach_distance
    G = len(widths)
    assert gripper.hand is not None
    widest, step = hand.opening_range[1], gripper.hand.opening_step
    opening = np.minimum(widths + 2.0 * clearance + gripper.hand.pregrasp_gap, widest)
    poses = (
        hand.T_tool_links(hand.state_for_width(opening))
        if G
        else np.zeros((0, len(hand.links), 4, 4))
    )
    reference = hand.T_tool_links(np.array([0.0]))[0]
    rigid = hand.rigid_hulls()
    shapes, index, offsets = [], [], []
    for e, (link, hull) in enumerate(zip(hand.hull_links, hand.hulls, strict=True)):
        if rigid[e]:
            at = trimesh.transform_points(hull, reference[link])
            shapes.append((_swept_body(at, sweep, clearance),))
            index.append(np.zeros(G, dtype=np.int64))
            offsets.append(poses[:, link, :3, 3] - reference[link, :3, 3])
            continue
        levels = np.ceil(np.round(opening / step, 6)).astype(np.int64)
        unique, which = np.unique(levels, return_inverse=True)
        level_poses = hand.T_tool_links(hand.state_for_width(np.minimum(unique * step, widest)))
        shapes.append(
            tuple(
                _swept_body(trimesh.transform_points(hull, T[link]), sweep, clearance)
                for T in level_poses
            )
        )
        index.append(which.reshape(-1).astype(np.int64))
        offsets.append(np.zeros((G, 3)))
    if wrist_size is not None and not _has_wrist(hand):
        low = min(
            float(trimesh.transform_points(h, reference[link])[:, 2].min())
            for link, h, r in zip(hand.hull_links, hand.hulls, rigid, strict=True)
            if r and link not in hand.fingers[0] + hand.fingers[1]
        )
        wx, wy, wz = wrist_size
        box = trimesh.creation.box(extents=(wx, wy, wz)).vertices + [0.0, 0.0, low - wz / 2]
        shapes.append((_swept_body(box, sweep, clearance),))
        index.append(np.zeros(G, dtype=np.int64))
        offsets.append(np.zeros((G, 3)))
    return SweptHand(
        tuple(shapes),
        np.array(index).reshape(len(shapes), G),
        np.array(offsets).reshape(len(shapes), G, 3),
    )


def _has_wrist(hand: HandModel) -> bool:
    """Whether a link fixed behind the palm has collision geometry (then it is the wrist)."""
    below = set(hand.description.subtree(hand.links[0]))
    return any(hand.links[link] not in below for link in hand.hull_links)


def _fcl_shape(vertices: np.ndarray, faces: np.ndarray) -> fcl.Convex:
    flat = np.concatenate([np.full((len(faces), 1), 3), faces], axis=1).reshape(-1)
    return fcl.Convex(vertices, len(faces), flat)


def mesh_collisions(
    vertices: np.ndarray,
    faces: np.ndarray,
    frames: np.ndarray,
    swept: SweptHand,
    where: np.ndarray | None = None,
    inside: callable | None = None,  # type: ignore[valid-type]
) -> np.ndarray:
    """Whether the swept hand at ``frames`` (G, H, 4, 4) T_target_grasp meets the triangles
    (``vertices`` (V, 3), ``faces`` (F, 3), target frame): (G, H) bool; with ``where`` only
    those orientations are tested. A body wholly inside a closed target meets no triangle,
    so where ``inside`` (points (N, 3) -> (N,) bool) is given, bodies' centres are tested too.

    Broad phase in numpy (each body's bounding sphere against the target's bounds), then
    fcl's convex-against-BVH narrow phase on what is left, most often blocking body first.
    """
    G, H = frames.shape[:2]
    blocked = np.zeros((G, H), dtype=bool)
    tested = np.ones((G, H), dtype=bool) if where is None else np.asarray(where, bool).copy()
    if not tested.any() or len(faces) == 0:
        return blocked
    centres, radii = swept.spheres()  # (E, G, 3), (E, G)
    R, t = frames[..., :3, :3], frames[..., :3, 3]
    world = t[:, :, None] + np.einsum("ghij,egj->ghei", R, centres)  # (G, H, E, 3)
    low, high = vertices.min(axis=0), vertices.max(axis=0)
    gap = np.linalg.norm(np.maximum(0.0, np.maximum(low - world, world - high)), axis=-1)
    near = (gap <= radii.T[:, None, :]) & tested[..., None]  # (G, H, E)
    bvh = fcl.BVHModel()
    bvh.beginModel(len(vertices), len(faces))
    bvh.addSubModel(vertices, faces)
    bvh.endModel()
    target = fcl.CollisionObject(bvh, fcl.Transform())
    request = fcl.CollisionRequest()
    probes = [
        [fcl.CollisionObject(_fcl_shape(v, f), fcl.Transform()) for v, f in bodies]
        for bodies in swept.shapes
    ]
    order = np.argsort(-near.sum(axis=(0, 1)), kind="stable")  # most often near first
    for g, h in zip(*np.nonzero(near.any(axis=-1)), strict=True):  # narrow phase in C++
        rotation = R[g, h]
        for e in order:
            if not near[g, h, e]:
                continue
            probe = probes[e][swept.shape_index[e, g]]
            probe.setTransform(fcl.Transform(rotation, t[g, h] + rotation @ swept.offsets[e, g]))
            if fcl.collide(probe, target, request, fcl.CollisionResult()) > 0:
                blocked[g, h] = True
                break
    open_ = tested & ~blocked
    if inside is not None and open_.any():
        points = world[open_].reshape(-1, 3)
        blocked[open_] = np.asarray(inside(points)).reshape(-1, world.shape[2]).any(axis=-1)
    return blocked


def plane_collisions(
    frames: np.ndarray, T_world_object: np.ndarray, swept: SweptHand, table_z: float
) -> np.ndarray:
    """Whether the swept hand reaches below ``z = table_z``: (P, G, H) bool for object frames
    ``frames`` (G, H, 4, 4) T_object_grasp and poses ``T_world_object`` (P, 4, 4). Closed
    form: the lowest vertex of every swept body."""
    row = np.einsum("pj,ghjk->pghk", T_world_object[:, 2, :], frames)  # (P, G, H, 4)
    G = frames.shape[0]
    lowest = np.full(row.shape[:3], np.inf)
    for e, bodies in enumerate(swept.shapes):
        for k, (vertices, _) in enumerate(bodies):
            grasps = np.flatnonzero(swept.shape_index[e] == k)
            if not len(grasps):
                continue
            r = row[:, grasps]  # (P, g, H, 4)
            z = (r[..., :3] @ vertices.T).min(axis=-1)
            z += np.einsum("pghi,gi->pgh", r[..., :3], swept.offsets[e, grasps]) + r[..., 3]
            lowest[:, grasps] = np.minimum(lowest[:, grasps], z)
    assert lowest.shape[1] == G
    return lowest < table_z


def box_collisions(frames: np.ndarray, swept: SweptHand, boxes: np.ndarray) -> np.ndarray:
    """Whether the swept hand at world grasp frames (G, H, 4, 4) meets any of the axis-aligned
    ``boxes`` (U, 2, 3) world min/max corners: (G, H) bool (fcl against the boxes' triangles,
    and each body's centre against the boxes, for a body wholly inside a board)."""
    meshes = [trimesh.creation.box(bounds=b) for b in boxes]
    soup = trimesh.util.concatenate(meshes)

    def inside(points: np.ndarray) -> np.ndarray:
        return (
            ((points[:, None] >= boxes[None, :, 0]) & (points[:, None] <= boxes[None, :, 1]))
            .all(-1)
            .any(-1)
        )

    return mesh_collisions(
        np.asarray(soup.vertices), np.asarray(soup.faces), frames, swept, inside=inside
    )
