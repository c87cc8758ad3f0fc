"""A bare embree scene for depth rays: distances only, in float32, no per-call conversions."""

from __future__ import annotations

import numpy as np
import trimesh

_MISS = np.float32(1e37)  # embreex's initial t: a ray that keeps it hit nothing


class DepthCaster:
    """Embree scene of one mesh (its own frame). ``distances`` gives the first-hit distance
    of each ray."""

    def __init__(self, mesh: trimesh.Trimesh) -> None:
        from embreex import mesh_construction, rtcore_scene

        self._scene = rtcore_scene.EmbreeScene()
        mesh_construction.TriangleMesh(
            self._scene,
            np.ascontiguousarray(mesh.vertices, dtype=np.float32),
            np.ascontiguousarray(mesh.faces, dtype=np.int32),
        )

    def distances(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """(n,) float32 ray parameter t of the first hit of each ray (inf where it misses):
        the distance for unit ``directions`` (n, 3) from ``origins`` (n, 3), else in units
        of each direction's length. The same t as :meth:`hits`, without the triangle."""
        # embree reads strided and broadcast rows as they are (here and in hits): no copies
        t = self._scene.run(
            np.asarray(origins, dtype=np.float32),
            np.asarray(directions, dtype=np.float32),
            query="DISTANCE",
        )
        t[t >= _MISS] = np.inf
        return t

    def hits(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n,) float32 ray parameter t of the first hit (inf where a ray misses; the distance
        for unit directions, else in units of each direction's length) and (n,) int32 index of
        the triangle hit first (-1 where none is)."""
        result = self._scene.run(
            np.asarray(origins, dtype=np.float32),
            np.asarray(directions, dtype=np.float32),
            output=1,
        )
        triangle = result["primID"]
        return np.where(triangle >= 0, result["tfar"], np.float32(np.inf)), triangle
