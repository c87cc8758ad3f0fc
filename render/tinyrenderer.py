"""pybullet's TinyRenderer as the reference depth renderer (one pybullet client per use)."""

from __future__ import annotations

import numpy as np

from gpnet_datagen.render.cameras import Camera
from gpnet_datagen.render.world import RenderWorld
from gpnet_datagen.workers.frames import xyzw_from_matrix

_OPENCV_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])


class TinyRenderer:
    """Rasterises the scene with pybullet's TinyRenderer in its own DIRECT client.

    Use as a context manager (or call :meth:`close`). pybullet's depth buffer is non-linear;
    it is turned into metric camera z with the near and far planes.
    """

    def __init__(self, near: float = 0.05, far: float = 10.0) -> None:
        import pybullet

        self._p = pybullet
        self.near, self.far = near, far
        self._client = pybullet.connect(pybullet.DIRECT)
        self._bodies: dict[int, tuple[int, int]] = {}

    def close(self) -> None:
        if self._client >= 0:
            self._p.disconnect(physicsClientId=self._client)
            self._client = -1

    def __enter__(self) -> TinyRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def render(self, scene: RenderWorld, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
        p, cid = self._p, self._client
        obj, table = self._load(scene)
        position = scene.T_world_object[:3, 3]
        orientation = xyzw_from_matrix(scene.T_world_object[:3, :3])
        p.resetBasePositionAndOrientation(obj, position, orientation, physicsClientId=cid)
        view = (_OPENCV_TO_OPENGL @ camera.T_camera_world).T.ravel()
        _, _, _, depth_buffer, segmentation = p.getCameraImage(
            camera.width,
            camera.height,
            viewMatrix=view.tolist(),
            projectionMatrix=self.projection(camera).T.ravel().tolist(),
            renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK * 0,
            physicsClientId=cid,
        )
        buffer = np.asarray(depth_buffer, dtype=np.float64).reshape(camera.height, camera.width)
        segmentation = np.asarray(segmentation).reshape(camera.height, camera.width)
        depth = self.far * self.near / (self.far - (self.far - self.near) * buffer)
        hit = segmentation >= 0
        return np.where(hit, depth, 0.0).astype(np.float32), segmentation == obj

    def render_instances(self, scene: RenderWorld, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
        """depth (H, W) float32 and instance (H, W) uint16, 1 on the object's pixels."""
        depth, mask = self.render(scene, camera)
        return depth, mask.astype(np.uint16)

    def render_views(
        self, scene: RenderWorld, cameras: list[Camera]
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """:meth:`render_instances` of each camera."""
        return [self.render_instances(scene, camera) for camera in cameras]

    def projection(self, camera: Camera) -> np.ndarray:
        """OpenGL projection (4, 4) of the pinhole intrinsics.

        TinyRenderer samples column u at x = u but returns row v from y = H - v, one row off
        OpenCV's centres (measured: with this shift it matches exact ray casting to float
        precision, and half a pixel either way costs up to 2 mm of depth on a tilted table).
        """
        w, h, n, f = camera.width, camera.height, self.near, self.far
        k = camera.intrinsics
        cx, cy = k[0, 2], k[1, 2] + 1.0
        return np.array(
            [
                [2 * k[0, 0] / w, 0.0, 1 - 2 * cx / w, 0.0],
                [0.0, 2 * k[1, 1] / h, 2 * cy / h - 1, 0.0],
                [0.0, 0.0, -(f + n) / (f - n), -2 * f * n / (f - n)],
                [0.0, 0.0, -1.0, 0.0],
            ]
        )

    def _load(self, scene: RenderWorld) -> tuple[int, int]:
        key = id(scene.mesh)
        if key not in self._bodies:
            p, cid = self._p, self._client
            p.resetSimulation(physicsClientId=cid)
            shape = p.createVisualShape(
                p.GEOM_MESH,
                vertices=scene.mesh.vertices.tolist(),
                indices=scene.mesh.faces.ravel().tolist(),
                physicsClientId=cid,
            )
            obj = p.createMultiBody(baseVisualShapeIndex=shape, physicsClientId=cid)
            half = [scene.floor_size[0] / 2, scene.floor_size[1] / 2, 0.025]
            table_shape = p.createVisualShape(p.GEOM_BOX, halfExtents=half, physicsClientId=cid)
            table = p.createMultiBody(
                baseVisualShapeIndex=table_shape,
                basePosition=[0.0, 0.0, scene.floor_z - 0.025],
                physicsClientId=cid,
            )
            self._bodies = {key: (obj, table)}
        return self._bodies[key]
