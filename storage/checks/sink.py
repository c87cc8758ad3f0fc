"""How far a scene's placed meshes reach into its support and into each other (SPEC §9,
§11a): the meshes' triangles, not only their vertices, so that a coarse mesh whose edge
crosses a 15-40 mm board without a vertex inside it is found.

World frame as SPEC §0, metres. A mesh is its vertices (V, 3) float64 and triangles (F, 3)
int64 in the object frame, placed by T_world_object (4, 4); the support is axis-aligned boxes
(B, 2, 3) world min/max corners. A mesh's reach into a box is the depth of its deepest surface
point inside it (the distance to the box's nearest face): per triangle a small linear program,
solved in closed form by its vertices for every triangle at once. A mesh's reach into another
mesh is the deepest of its vertices and of points along its edges (at most
:data:`EDGE_STEP` apart) inside the other's solid. (python-fcl's penetration depths between
triangles are not the reach: 7.35 mm and 400 mm for a plank 2 mm into a board, as a box and
as a mesh.)
"""

from __future__ import annotations

import itertools

import numpy as np
import trimesh

from gpnet_datagen.schemas.scenes import OPEN_TABLE_THICKNESS, SceneRecord

_CHUNK = 2048  # triangles a box at a time (84 small systems each)
EDGE_STEP = 1e-3  # m between the points along an edge tested inside another mesh
# the 84 choices of 3 of a triangle's 9 constraints (3 barycentric, 6 box faces)
_VERTICES = np.array(list(itertools.combinations(range(9), 3)))


def support_boxes(scene: SceneRecord, table_size: tuple[float, float]) -> np.ndarray:
    """(U, 2, 3) world min/max corners of what a scene's objects stand on: its unit's boxes,
    or the open table's slab of ``table_size``."""
    if len(scene.support_boxes):
        return scene.support_boxes
    hx, hy, top = table_size[0] / 2, table_size[1] / 2, scene.support_z
    return np.array([[[-hx, -hy, top - OPEN_TABLE_THICKNESS], [hx, hy, top]]])


def scene_depths(
    scene: SceneRecord,
    meshes: dict[str, tuple[np.ndarray, np.ndarray]],
    table_size: tuple[float, float],
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`placed_depths` of a clutter scene's objects, their meshes (vertices, faces) by
    object id."""
    return placed_depths(
        [meshes[oid] for oid in scene.object_ids],
        scene.T_world_object,
        support_boxes(scene, table_size),
    )


def placed_depths(
    meshes: list[tuple[np.ndarray, np.ndarray]], T_world_object: np.ndarray, boxes: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The deepest reach of each of K placed ``meshes`` at T_world_object (K, 4, 4) into the
    support's ``boxes`` (B, 2, 3): (K,) float64, m; and into each other: (K, K) float64, m,
    symmetric (the deeper of the two ways), 0 on the diagonal and where bounds do not meet."""
    count = len(meshes)
    into_support, into_others = np.zeros(count), np.zeros((count, count))
    if not count:
        return into_support, into_others
    world = [
        np.asarray(v, np.float64) @ T[:3, :3].T + T[:3, 3]
        for (v, _), T in zip(meshes, T_world_object, strict=True)
    ]
    faces = [np.asarray(f, np.int64) for _, f in meshes]
    boxes = np.asarray(boxes, np.float64).reshape(-1, 2, 3)
    for k in range(count):
        into_support[k] = triangles_into_boxes(world[k][faces[k]], boxes)
    bounds = np.array([[v.min(axis=0), v.max(axis=0)] for v in world]).reshape(-1, 2, 3)
    pairs = np.triu(_overlap(bounds, bounds), 1)
    for a, b in zip(*np.nonzero(pairs), strict=True):
        depth = max(
            _points_into(world[a], faces[a], world[b], faces[b]),
            _points_into(world[b], faces[b], world[a], faces[a]),
        )
        into_others[a, b] = into_others[b, a] = depth
    return into_support, into_others


def triangles_into_boxes(triangles: np.ndarray, boxes: np.ndarray) -> float:
    """The depth, m, of the deepest point of ``triangles`` (N, 3, 3) world inside any of
    ``boxes`` (B, 2, 3) (0 where none reaches in): per triangle and box the largest t with a
    point p of the triangle at least t inside each of the box's six faces, a linear program in
    (u, v, t) whose optimum lies where three of its nine constraints meet."""
    deepest = 0.0
    if not len(triangles):
        return deepest
    low_t, high_t = triangles.min(axis=1), triangles.max(axis=1)
    for low, high in boxes:
        near = np.flatnonzero(np.all((low_t < high) & (high_t > low), axis=1))
        for chunk in range(0, len(near), _CHUNK):
            deepest = max(
                deepest, _deepest_in_box(triangles[near[chunk : chunk + _CHUNK]], low, high)
            )
    return max(deepest, 0.0)


def _deepest_in_box(triangles: np.ndarray, low: np.ndarray, high: np.ndarray) -> float:
    """:func:`triangles_into_boxes` for one box (low, high (3,)); -inf for no triangles."""
    if not len(triangles):
        return -np.inf
    a = triangles[:, 0]
    e1, e2 = triangles[:, 1] - a, triangles[:, 2] - a
    n = len(a)
    G = np.zeros((n, 9, 3))
    h = np.zeros((n, 9))
    G[:, 0, 0] = G[:, 1, 1] = -1.0  # u >= 0, v >= 0
    G[:, 2, :2] = 1.0  # u + v <= 1
    h[:, 2] = 1.0
    G[:, 3:6, 0], G[:, 3:6, 1], G[:, 3:6, 2] = -e1, -e2, 1.0  # t <= p - low
    h[:, 3:6] = a - low
    G[:, 6:9, 0], G[:, 6:9, 1], G[:, 6:9, 2] = e1, e2, 1.0  # t <= high - p
    h[:, 6:9] = high - a
    Gs, hs = G[:, _VERTICES], h[:, _VERTICES]  # (n, 84, 3, 3), (n, 84, 3)
    det = np.linalg.det(Gs)
    regular = np.abs(det) > 1e-18
    Gs = np.where(regular[..., None, None], Gs, np.eye(3))
    x = np.linalg.solve(Gs, hs[..., None])[..., 0]  # (n, 84, 3)
    slack = np.einsum("nij,nkj->nki", G, x) - h[:, None]  # (n, 84, 9)
    feasible = regular & np.all(slack <= 1e-12, axis=-1)
    t = np.where(feasible, x[..., 2], -np.inf)
    return float(t.max())


def _points_into(
    vertices: np.ndarray, faces: np.ndarray, other: np.ndarray, other_faces: np.ndarray
) -> float:
    """The depth, m, of the deepest of one mesh's vertices and edge points (world) inside the
    other mesh's solid (watertight; world), 0 where none lies inside."""
    low, high = other.min(axis=0), other.max(axis=0)
    edges = np.unique(np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1), axis=0)
    start, end = vertices[edges[:, 0]], vertices[edges[:, 1]]
    inside_bounds = np.all(
        (np.minimum(start, end) <= high) & (np.maximum(start, end) >= low), axis=1
    )
    start, end = start[inside_bounds], end[inside_bounds]
    if not len(start):
        return 0.0
    steps = np.maximum(np.ceil(np.linalg.norm(end - start, axis=1) / EDGE_STEP), 1).astype(int)
    owner = np.repeat(np.arange(len(start)), steps + 1)
    fraction = np.concatenate([np.linspace(0.0, 1.0, s + 1) for s in steps])
    points = start[owner] + fraction[:, None] * (end - start)[owner]
    points = points[np.all((points >= low) & (points <= high), axis=1)]
    if not len(points):
        return 0.0
    mesh = trimesh.Trimesh(other, other_faces, process=False)
    inside = mesh.contains(points)
    if not inside.any():
        return 0.0
    _, distance, _ = trimesh.proximity.closest_point(mesh, points[inside])
    return float(np.max(distance))


def _overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a), len(b)) bool: the axis-aligned bounds a (n, 2, 3) and b (m, 2, 3) meet."""
    return np.all(
        (a[:, None, 0] <= b[None, :, 1]) & (b[None, :, 0] <= a[:, None, 1]), axis=-1
    ).reshape(len(a), len(b))
