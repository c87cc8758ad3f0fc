"""Depth renderers behind one interface: ``render(scene, camera) -> (depth, mask)``.

depth : (H, W) float32, metres along the optical axis (camera z), 0 where nothing is hit;
mask : (H, W) bool, pixels where the object is the nearest surface. The ray caster also
gives the instance of every pixel, from the id of the triangle its ray hits first.
"""

from __future__ import annotations

from typing import Protocol

import cv2
import numpy as np
import trimesh

from gpnet_datagen.render.cameras import Camera
from gpnet_datagen.render.raycaster import DepthCaster
from gpnet_datagen.render.world import RenderWorld


class DepthRenderer(Protocol):
    """Anything that renders a scene's depth and object mask (or instance map) for a
    camera."""

    def render(self, scene: RenderWorld, camera: Camera) -> tuple[np.ndarray, np.ndarray]: ...

    def render_instances(
        self, scene: RenderWorld, camera: Camera
    ) -> tuple[np.ndarray, np.ndarray]: ...

    def render_views(
        self, scene: RenderWorld, cameras: list[Camera]
    ) -> list[tuple[np.ndarray, np.ndarray]]: ...


class RayCastRenderer:
    """Embree rays for the pixels inside the object's projected bounds; the table plane in
    closed form for every pixel. Exact for a pinhole camera (no rasterisation)."""

    def __init__(self) -> None:
        self._casters: dict[int, tuple[trimesh.Trimesh, DepthCaster]] = {}
        self._vertex_groups: dict[int, list[np.ndarray]] = {}

    def render(self, scene: RenderWorld, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
        depth, instance = self.render_instances(scene, camera)
        return depth, instance > 0

    def render_instances(self, scene: RenderWorld, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
        """depth (H, W) float32 and instance (H, W) uint16: 0 where the table or nothing is
        the nearest surface, else the instance of the triangle hit first (SPEC §9: from the
        hit geometry, never from comparing depths)."""
        return self.render_views(scene, [camera])[0]

    def render_views(
        self, scene: RenderWorld, cameras: list[Camera]
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """:meth:`render_instances` of each camera (all of one image size), the same bytes:
        the small arrays of the table's depth of all of them at once (:func:`_table_depths`),
        each view's images arrays of their own, its rays cast and merged alone."""
        depths = _table_depths(scene, cameras)
        instances = [np.zeros(depth.shape, dtype=np.uint16) for depth in depths]
        rays = views_rays(scene, cameras, self._groups(scene))
        for camera, view_rays, depth, instance in zip(
            cameras, rays, depths, instances, strict=True
        ):
            if view_rays is not None:
                self._merge_hits(scene, camera, view_rays, depth, instance)
        return list(zip(depths, instances, strict=True))

    def _merge_hits(
        self,
        scene: RenderWorld,
        camera: Camera,
        rays: tuple[tuple[np.ndarray, np.ndarray], np.ndarray, np.ndarray],
        depth: np.ndarray,
        instance: np.ndarray,
    ) -> None:
        """The camera's ``rays`` (:func:`object_rays`) cast, and each hit nearer than the
        table written into ``depth`` (H, W) float32 (the table's) and ``instance`` (H, W)
        uint16 (zeros), in place."""
        (v, u), origins, directions = rays
        # directions have camera z = 1 per unit of t: the hit's t is its depth
        caster = self.caster(scene.mesh)
        if scene.face_instance is None:
            z = caster.distances(origins, directions)
        else:
            z, triangle = caster.hits(origins, directions)
        flat = v * camera.width
        flat += u
        image = depth.ravel()
        under = image[flat]
        # a hit is nearer than the table where it is on the table (depth > 0), else wherever
        # it hit (t < inf); the float32 table depth can round to <= 0 at the horizon
        nearer = z < np.where(under > 0, under, np.float32(np.inf))
        image[flat] = np.where(nearer, z, under)
        if scene.face_instance is None:  # as uint16: numpy scatters a bool with a slow cast
            instance.ravel()[flat] = nearer.astype(np.uint16)
        else:
            instance.ravel()[flat] = np.where(
                nearer, scene.face_instance[np.maximum(triangle, 0)], 0
            )

    def rays(
        self, scene: RenderWorld, camera: Camera
    ) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray, np.ndarray] | None:
        """The rays this renderer casts for a view (:func:`object_rays` over the hull
        vertices of each of the scene's instances)."""
        return object_rays(scene, camera, self._groups(scene))

    def caster(self, mesh: trimesh.Trimesh) -> DepthCaster:
        """The embree scene of ``mesh``, built once and kept while the mesh is the same."""
        key = id(mesh)
        if key not in self._casters:  # keep the mesh referenced so its id stays unique
            self._casters = {key: (mesh, DepthCaster(mesh))}
            self._vertex_groups = {}
        return self._casters[key][1]

    def _groups(self, scene: RenderWorld) -> list[np.ndarray]:
        """The hull vertices (n_k, 3) of each instance of the scene's mesh (the objects, then
        a unit as one group), kept with the mesh's caster: each casts rays over its own
        projected bounds, so the pixels between objects cost no rays."""
        self.caster(scene.mesh)
        key = id(scene.mesh)
        if key not in self._vertex_groups:
            # plain arrays: trimesh's TrackedArray runs Python hooks on every operation
            faces, vertices = np.asarray(scene.mesh.faces), np.asarray(scene.mesh.vertices)
            if scene.face_instance is None:
                groups = [hull_vertices(vertices)]
            else:
                groups = [
                    hull_vertices(vertices[_used(faces[scene.face_instance == k], len(vertices))])
                    for k in np.unique(scene.face_instance)
                ]
            self._vertex_groups = {key: groups}
        return self._vertex_groups[key]


def _used(faces: np.ndarray, count: int) -> np.ndarray:
    """(count,) bool the vertices that ``faces`` (F, 3) use: ``np.unique(faces)`` as a mask,
    the same vertices in the same order, without the sort."""
    used = np.zeros(count, dtype=bool)
    used[faces.ravel()] = True
    return used


def hull_vertices(points: np.ndarray) -> np.ndarray:
    """The vertices (m, 3) of the convex hull of ``points`` (n, 3), or all of them where the
    hull is degenerate (flat or too few points).

    A view needs only these: the projection of a convex hull is the hull of its vertices'
    projections, and the nearest and farthest depths and the widest image coordinates of
    the points are met at hull vertices, so :func:`object_rays` makes the same decisions
    from them for a tenth of the vertices or fewer.
    """
    from scipy.spatial import ConvexHull, QhullError

    try:
        return points[np.sort(ConvexHull(points).vertices)]
    except (QhullError, ValueError):
        return points


def object_rays(
    scene: RenderWorld, camera: Camera, groups: list[np.ndarray] | None = None
) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray, np.ndarray] | None:
    """The rays cast for a view: the pixels (v, u) (n,) that can show a vertex group
    (n_k, 3) of the mesh (default: all its vertices), row by row, and per pixel the ray's
    origin and direction (n, 3) float32 in the mesh frame, the direction scaled to camera
    z = 1; None when nothing is in view.

    A group's surface lies inside the convex hull of its vertices, so its pixels lie inside
    the hull of their projections (grown by a pixel, so that no pixel centre on the boundary
    is lost): the rays outside it could only miss, and are not cast.
    """
    return views_rays(scene, [camera], groups)[0]


def views_rays(
    scene: RenderWorld, cameras: list[Camera], groups: list[np.ndarray] | None = None
) -> list[tuple[tuple[np.ndarray, np.ndarray], np.ndarray, np.ndarray] | None]:
    """:func:`object_rays` of each camera (all of one image size): the cameras' small
    matrices and the groups' outlines made for all of them at once, each view's pixels and
    rays alone (every step elementwise per camera: a view's rays are those it has alone)."""
    h, w = cameras[0].height, cameras[0].width
    groups = groups or [np.asarray(scene.mesh.vertices)]
    T_camera_object = np.stack([c.T_camera_world @ scene.T_world_object for c in cameras])
    k = np.stack([c.intrinsics for c in cameras])  # (B, 3, 3)
    outlines = [_outlines(g, T_camera_object, k, h, w) for g in groups]
    T_object_camera = np.linalg.inv(T_camera_object)
    R = T_object_camera[:, :3, :3].astype(np.float32)  # camera axes, mesh frame
    origins = T_object_camera[:, :3, 3].astype(np.float32)
    columns = ((np.arange(w) - k[:, 0, 2:3]) / k[:, 0, 0:1]).astype(np.float32)  # (B, W)
    rows = ((np.arange(h) - k[:, 1, 2:3]) / k[:, 1, 1:2]).astype(np.float32)  # (B, H)
    out: list[tuple[tuple[np.ndarray, np.ndarray], np.ndarray, np.ndarray] | None] = []
    for b in range(len(cameras)):
        shapes = [o[b] for o in outlines if o[b] is not None]
        if not shapes:
            out.append(None)
            continue
        v, u = _pixels(shapes, h, w)
        x, y = columns[b][u], rows[b][v]
        directions = np.empty((3, len(u)), np.float32)  # per axis, then seen as (n, 3)
        term = np.empty(len(u), np.float32)
        for j in range(3):
            np.multiply(x, R[b, j, 0], out=directions[j])
            np.multiply(y, R[b, j, 1], out=term)
            directions[j] += term
            directions[j] += R[b, j, 2]
        out.append(((v, u), np.broadcast_to(origins[b], (len(u), 3)), directions.T))
    return out


_GROW = np.ones((3, 3), np.uint8)
_SHIFT = 4  # sub-pixel bits of the hull's corners
_WHOLE = np.zeros((0, 1, 2), np.int32)  # an outline of the whole image


def _outlines(
    vertices: np.ndarray, T_camera_object: np.ndarray, k: np.ndarray, h: int, w: int
) -> list[np.ndarray | None]:
    """For each of B cameras (T_camera_object (B, 4, 4), intrinsics k (B, 3, 3), images h x w),
    the projected convex hull (m, 1, 2) int32 of ``vertices`` (n, 3), object frame, in pixels
    scaled by 2**_SHIFT; an empty (0, 1, 2) array for the whole image (the camera is inside
    the group's extent, or near its plane); None when none is in front of the camera or the
    hull is wholly outside the image."""
    points = np.matmul(vertices, T_camera_object[:, :3, :3].transpose(0, 2, 1))
    points += T_camera_object[:, None, :3, 3]  # (B, n, 3), camera frames
    z = points[:, :, 2]
    front, behind = z.max(axis=1) > 0, z.min(axis=1) <= 0
    with np.errstate(divide="ignore", invalid="ignore"):  # views behind: not projected
        uvw = np.matmul(points, k.transpose(0, 2, 1))
        uv = uvw[:, :, :2] / uvw[:, :, 2:3]
        reach = np.abs(uv).max(axis=(1, 2))
    near = reach > 8 * max(h, w)  # near the camera plane
    out: list[np.ndarray | None] = []
    for b in range(len(k)):
        if not front[b]:
            out.append(None)
            continue
        if behind[b] or near[b]:
            out.append(_WHOLE)
            continue
        hull = cv2.convexHull(np.round(uv[b] * (1 << _SHIFT)).astype(np.int32))
        corners = hull.reshape(-1, 2)
        low_u, low_v = (corners.min(axis=0) >> _SHIFT).tolist()
        high_u, high_v = (corners.max(axis=0) >> _SHIFT).tolist()
        wholly_outside = min(high_u, high_v) < -1 or low_u > w or low_v > h
        out.append(None if wholly_outside else hull)
    return out


def _pixels(shapes: list[np.ndarray], h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows and columns (n,) int64, row by row, of the pixels inside any outline (grown by
    one pixel), within the image; they are marked in the window of the outlines' bounds."""
    if any(len(s) == 0 for s in shapes):  # the whole image
        v, u = np.nonzero(np.ones((h, w), bool))
        return v, u
    corners = np.concatenate(shapes)[:, 0] >> _SHIFT
    u0, v0 = np.maximum(corners.min(axis=0) - 2, 0)
    u1, v1 = np.minimum(corners.max(axis=0) + 3, (w, h))
    if u0 >= u1 or v0 >= v1:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    window = np.zeros((v1 - v0, u1 - u0), np.uint8)
    offset = np.array([u0, v0], np.int32) << _SHIFT
    for hull in shapes:
        cv2.fillConvexPoly(window, hull - offset, 1, lineType=cv2.LINE_8, shift=_SHIFT)
    if len(shapes) > 1:  # several hulls: their union, grown
        return _runs(cv2.dilate(window, _GROW), v0, u0)
    return _grown_spans(window, v0, u0)


def _runs(window: np.ndarray, v0: int, u0: int) -> tuple[np.ndarray, np.ndarray]:
    """The marked pixels (v, u) of ``window`` (h, w) uint8 0 / 1, row by row, from the runs
    of each row (found where a row padded with a 0 on either side steps up or down), as
    ``np.nonzero`` gives them, in a pass over the window and one over the runs."""
    h, w = window.shape
    padded = np.zeros((h, w + 2), np.int8)
    padded[:, 1:-1] = window
    step = np.diff(padded.ravel())
    first, last = np.flatnonzero(step == 1) + 1, np.flatnonzero(step == -1)
    rows = first // (w + 2)
    return np.repeat(rows + v0, last - first + 1), span_indices(
        first - rows * (w + 2) - 1 + u0, last - first + 1
    )


def _grown_spans(window: np.ndarray, v0: int, u0: int) -> tuple[np.ndarray, np.ndarray]:
    """The pixels (v, u) of one filled convex shape in ``window`` (h, w) uint8, grown by one
    pixel: each row holds the span from the leftmost to the rightmost filled pixel of it and
    its two neighbour rows, one pixel wider on each side (a superset of the shape grown by a
    3 x 3 square), generated span by span without a pass over the pixels.

    A convex shape's filled rows are one run: only they are searched (a shape whose rows are
    not one run is taken as the union of hulls is, by :func:`_runs` of it grown)."""
    h, w = window.shape
    marked = window.view(bool)  # 0 / 1: numpy's argmax is much faster on bool than on uint8
    filled = np.flatnonzero(marked.any(axis=1))
    if not len(filled):
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    top, bottom = int(filled[0]), int(filled[-1])
    if bottom - top + 1 != len(filled):
        return _runs(cv2.dilate(window, _GROW), v0, u0)
    band = marked[top : bottom + 1]
    # rows top - 1 .. bottom + 1: the filled rows' first and last pixels, padded with an
    # empty row (first w, last -1) on either side, each row then taking its neighbours'
    first, last = np.full(len(band) + 4, w), np.full(len(band) + 4, -1)
    first[2:-2] = band.argmax(axis=1)
    last[2:-2] = w - 1 - band[:, ::-1].argmax(axis=1)
    low = np.minimum(np.minimum(first[:-2], first[1:-1]), first[2:])
    high = np.maximum(np.maximum(last[:-2], last[1:-1]), last[2:])
    cut_top, cut_bottom = int(top == 0), int(bottom == h - 1)  # grown rows outside the window
    low = np.maximum(low[cut_top : len(low) - cut_bottom] - 1, 0)
    high = np.minimum(high[cut_top : len(high) - cut_bottom] + 1, w - 1)
    counts = high - low + 1
    rows = np.arange(top - 1 + cut_top + v0, bottom + 2 - cut_bottom + v0)
    return np.repeat(rows, counts), span_indices(low + u0, counts)


def _table_depth(scene: RenderWorld, camera: Camera) -> np.ndarray:
    """Depth (H, W) float32 of the table top alone, 0 off the table or above the horizon."""
    return _table_depths(scene, [camera])[0]


def _table_depths(scene: RenderWorld, cameras: list[Camera]) -> list[np.ndarray]:
    """Depth (H, W) float32 of the table top alone from each of the B cameras (all of one
    image size), 0 off the table or above the horizon.

    For the ray (x, y, 1) of pixel (u, v), 1 / depth and the hit's world x / depth and
    y / depth are affine in (u, v). Each condition for lying on the table top is then linear
    in u along a row, so every row's table pixels are one interval, found per row. Every
    step is elementwise per camera, so a batch gives each camera's bytes of a batch of one.
    """
    h, w = cameras[0].height, cameras[0].width
    if any((c.height, c.width) != (h, w) for c in cameras):
        raise ValueError("cameras of one batch must share an image size")
    k = np.stack([c.intrinsics for c in cameras])  # (B, 3, 3)
    pose = np.stack([c.T_world_camera for c in cameras])  # (B, 4, 4)
    rotation, position = pose[:, :3, :3], pose[:, :3, 3]
    height = scene.floor_z - position[:, 2:3]  # (B, 1), < 0 for a camera above the table
    hx, hy = scene.floor_size[0] / 2, scene.floor_size[1] / 2
    inverse = rotation[:, 2] / height  # (B, 3): 1 / depth = inverse · (x, y, 1)
    x_row = rotation[:, 0] + position[:, 0:1] * inverse  # world x / depth
    y_row = rotation[:, 1] + position[:, 1:2] * inverse
    # conditions g · (x, y, 1) >= 0 (B, 5, 3): in front of the camera, inside the table's edges
    conditions = np.stack(
        [
            inverse,
            hx * inverse - x_row,
            hx * inverse + x_row,
            hy * inverse - y_row,
            hy * inverse + y_row,
        ],
        axis=1,
    )
    y = (np.arange(h) - k[:, 1, 2:3]) / k[:, 1, 1:2]  # (B, H)
    a = conditions[:, :, 0:1]  # (B, 5, 1) coefficient of x, per condition
    c = conditions[:, :, 1:2] * y[:, None] + conditions[:, :, 2:3]  # (B, 5, H)
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = -c / a
    low = np.where(a > 0, bound, -np.inf).max(axis=1)  # (B, H)
    high = np.where(a < 0, bound, np.inf).min(axis=1)
    flat_ok = np.where(a == 0, c >= 0, True).all(axis=1)
    # pixel columns j with low <= (j - cx) / fx <= high
    fx, cx = k[:, 0, 0:1], k[:, 0, 2:3]  # (B, 1)
    first = np.ceil(np.clip(low * fx + cx, -1, w + 1)).astype(int)
    last = np.floor(np.clip(high * fx + cx, -1, w + 1)).astype(int)
    first, last = np.maximum(first, 0), np.where(flat_ok, np.minimum(last, w - 1), -1)
    x = ((np.arange(w) - cx) / fx).astype(np.float32)  # (B, W)
    # each row's constant plus the row vector, written once (the same float32 sums as
    # filling the rows first and adding the vector after, one pass over the image fewer);
    # each view's image an array of its own, that its record holds without a copy
    rows = (inverse[:, 1:2] * y + inverse[:, 2:3]).astype(np.float32)[:, :, None]  # (B, H, 1)
    columns = inverse[:, 0:1].astype(np.float32) * x  # (B, W)
    whole = (first.max(axis=1) == 0) & (last.min(axis=1) == w - 1)  # rows all on the table
    depths = []
    for b in range(len(cameras)):
        depth = np.add(rows[b], columns[b])
        with np.errstate(divide="ignore", over="ignore"):  # off the table: overwritten below
            np.divide(np.float32(1.0), depth, out=depth)
        if not whole[b]:
            _off_the_table(depth, first[b], last[b])
        depths.append(depth)
    return depths


def _off_the_table(depth: np.ndarray, first: np.ndarray, last: np.ndarray) -> None:
    """Zero, in place, the pixels of ``depth`` (H, W) outside each row's table columns
    ``first`` .. ``last`` (H,) (a row with last < first is all off the table)."""
    w = depth.shape[1]
    span = last - first + 1
    depth[span <= 0] = 0
    cut = np.flatnonzero((span > 0) & ((first > 0) | (last < w - 1)))
    starts = np.concatenate([cut * w, cut * w + last[cut] + 1])
    counts = np.concatenate([first[cut], w - 1 - last[cut]])
    depth.ravel()[span_indices(starts, counts)] = 0


def span_indices(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """The indices (sum(counts),) int64 of the spans ``starts[i] .. starts[i] + counts[i] - 1``
    (starts, counts (n,) int, counts >= 0), span after span."""
    ends = np.cumsum(counts)
    return np.arange(int(ends[-1]) if len(ends) else 0) + np.repeat(starts - ends + counts, counts)
