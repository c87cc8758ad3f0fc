"""Do the stable poses hold? Each is settled in pybullet (SPEC §2a).

World frame as SPEC §0: the table top at ``z = table_z``, gravity along -z. One body alone on
a plane touches it only on its convex hull, so the object is its mesh's convex hull, with the
mesh's own mass, centre of mass and inertia set explicitly (pybullet would take a hull's), on
a static box, in a world of :mod:`workers.physics.physics`. The exact convex pieces
(:mod:`workers.grasps.collision`) are for contact with other bodies (scenes, furniture, fingers).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from gpnet_datagen.schemas.config import StablePoseConfig
from gpnet_datagen.schemas.scenes import OPEN_TABLE_THICKNESS
from gpnet_datagen.workers.physics.physics import StaticBox, World, WorldSettings

_MASS = 0.1  # kg: the motion of a rigid body resting under gravity does not depend on it
# The table the poses rest on: 2 x 2 m, 0.1 m thick; the object's friction is the contact's
# (Bullet multiplies the two bodies' coefficients).
_TABLE_SIZE, _TABLE_THICKNESS, _TABLE_FRICTION = (2.0, 2.0), OPEN_TABLE_THICKNESS, 1.0


@dataclass(frozen=True)
class RigidHull:
    """What the settle of one object needs: its convex hull and mass properties.

    vertices : (n, 3) float64, the hull's vertices in the principal frame: object frame
        rotated by ``R_object_principal`` (origin = centre of mass)
    R_object_principal : (3, 3) float64, columns the principal axes in the object frame
    inertia : (3,) float64, principal moments, kg m², of the mesh's own solid at ``_MASS``
    """

    vertices: np.ndarray
    R_object_principal: np.ndarray
    inertia: np.ndarray

    @classmethod
    def of(cls, mesh: trimesh.Trimesh) -> RigidHull:
        """The hull and mass properties of the watertight ``mesh`` (object frame, centre of
        mass at the origin): the solid's inertia, not the hull's (a cup is not its hull)."""
        tensor = np.asarray(mesh.moment_inertia, dtype=np.float64) * (_MASS / mesh.mass)
        moments, axes = np.linalg.eigh(tensor)
        if np.linalg.det(axes) < 0:
            axes[:, 2] = -axes[:, 2]
        hull = np.asarray(mesh.convex_hull.vertices, dtype=np.float64)
        return cls(hull @ axes, axes, np.maximum(moments, 1e-12))


def settle_motion(
    body: RigidHull,
    T_world_object: np.ndarray,
    table_z: float,
    config: StablePoseConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """How far each pose moves when left alone on the table.

    T_world_object : (P, 4, 4). Returns the centre of mass's displacement (P,) metres and the
    rotation (P,) degrees after ``config.settle_seconds``; one fresh world per call.
    """
    table = StaticBox.table(table_z, _TABLE_SIZE, _TABLE_THICKNESS, _TABLE_FRICTION)
    settings = WorldSettings(
        config.settle_time_step, config.settle_solver_iterations, supports=(table,)
    )
    with World(settings) as world:
        handle = world.add_convex(
            [body.vertices],
            _MASS,
            config.settle_friction,
            localInertiaDiagonal=body.inertia.tolist(),
            collisionMargin=config.settle_collision_margin,
        )
        steps = int(np.ceil(config.settle_seconds / config.settle_time_step))
        moved = np.zeros(len(T_world_object))
        turned = np.zeros(len(T_world_object))
        for k, T in enumerate(T_world_object):
            T_start = np.eye(4)  # the body's frame is the principal one
            T_start[:3, :3] = T[:3, :3] @ body.R_object_principal
            T_start[:3, 3] = T[:3, 3]
            world.place(handle, T_start, still=True)
            world.step(steps)
            T_end = world.pose(handle)
            moved[k] = float(np.linalg.norm(T_end[:3, 3] - T_start[:3, 3]))
            cosine = (np.trace(T_start[:3, :3].T @ T_end[:3, :3]) - 1.0) / 2.0
            turned[k] = float(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0))))
        return moved, turned
