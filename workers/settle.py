"""Do the stable poses hold? Each is settled in pybullet (SPEC §2a).

World frame as SPEC §0: the table top at ``z = table_z``, gravity along -z. One body alone on
a plane touches it only on its convex hull, so the object is its mesh's convex hull, with the
mesh's own mass, centre of mass and inertia set explicitly (pybullet would take a hull's), on
a static box. The exact convex pieces (:mod:`workers.collision`) are for contact with other
bodies (:func:`convex_body`: scenes, furniture, fingers).
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from gpnet_datagen.schemas.config import StablePoseConfig
from gpnet_datagen.workers.frames import xyzw_from_matrix

_MASS = 0.1  # kg: the motion of a rigid body resting under gravity does not depend on it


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
    rotation (P,) degrees after ``config.settle_seconds``; one fresh pybullet client per call.
    """
    import pybullet as p

    client = p.connect(p.DIRECT)
    try:
        p.setGravity(0, 0, -9.81, physicsClientId=client)
        p.setPhysicsEngineParameter(
            fixedTimeStep=config.settle_time_step,
            numSolverIterations=config.settle_solver_iterations,
            physicsClientId=client,
        )
        table = p.createMultiBody(
            0.0,
            p.createCollisionShape(p.GEOM_BOX, halfExtents=(1, 1, 0.05), physicsClientId=client),
            basePosition=(0.0, 0.0, table_z - 0.05),
            physicsClientId=client,
        )
        p.changeDynamics(table, -1, lateralFriction=1.0, physicsClientId=client)
        shape = p.createCollisionShape(
            p.GEOM_MESH, vertices=body.vertices.tolist(), physicsClientId=client
        )
        handle = p.createMultiBody(_MASS, shape, physicsClientId=client)
        p.changeDynamics(
            handle,
            -1,
            lateralFriction=config.settle_friction,
            localInertiaDiagonal=body.inertia.tolist(),
            collisionMargin=config.settle_collision_margin,
            physicsClientId=client,
        )
        steps = int(np.ceil(config.settle_seconds / config.settle_time_step))
        moved = np.zeros(len(T_world_object))
        turned = np.zeros(len(T_world_object))
        for k, T in enumerate(T_world_object):
            start = T[:3, 3].tolist()
            R_start = T[:3, :3] @ body.R_object_principal  # the body's frame is the principal one
            p.resetBasePositionAndOrientation(
                handle, start, xyzw_from_matrix(R_start), physicsClientId=client
            )
            p.resetBaseVelocity(handle, [0, 0, 0], [0, 0, 0], physicsClientId=client)
            for _ in range(steps):
                p.stepSimulation(physicsClientId=client)
            position, orientation = p.getBasePositionAndOrientation(handle, physicsClientId=client)
            R = np.reshape(p.getMatrixFromQuaternion(orientation), (3, 3))
            moved[k] = float(np.linalg.norm(np.subtract(position, start)))
            cosine = (np.trace(R_start.T @ R) - 1.0) / 2.0
            turned[k] = float(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0))))
        return moved, turned
    finally:
        p.disconnect(client)


def convex_body(
    p,
    client: int,
    pieces: list[np.ndarray],
    mass: float,
    friction: float,
    hulls: list[tuple[np.ndarray, np.ndarray]] | None = None,
) -> int:
    """A rigid compound of the convex ``pieces`` ((n_k, 3) float64, object frame, origin =
    centre of mass) in pybullet ``client``; its base frame is the object frame (the inertial
    frame sits at the base origin), placed at the world origin. ``hulls``: the pieces'
    :func:`piece_hulls`, where the caller keeps them."""
    if len(pieces) == 1:
        shape = p.createCollisionShape(
            p.GEOM_MESH, vertices=pieces[0].tolist(), physicsClientId=client
        )
    else:  # pybullet reads an OBJ's objects as the convex parts of one compound shape
        with tempfile.TemporaryDirectory(prefix="datagen-settle-") as folder:
            path = Path(folder, "pieces.obj")
            write_pieces_obj(hulls or piece_hulls(pieces), path)
            shape = p.createCollisionShape(p.GEOM_MESH, fileName=str(path), physicsClientId=client)
    body = p.createMultiBody(mass, shape, physicsClientId=client)
    p.changeDynamics(body, -1, lateralFriction=friction, physicsClientId=client)
    return int(body)


def piece_hulls(pieces: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each convex piece's hull: vertices (n, 3) float64 and triangles (f, 3), outward."""
    out = []
    for piece in pieces:
        hull = trimesh.convex.convex_hull(piece)
        out.append((np.asarray(hull.vertices, np.float64), np.asarray(hull.faces)))
    return out


def write_pieces_obj(hulls: list[tuple[np.ndarray, np.ndarray]], path: Path) -> None:
    """One OBJ with an ``o`` object per convex hull (:func:`piece_hulls`); pybullet loads it
    as a compound shape."""
    lines, offset = [], 1
    for k, (vertices, faces) in enumerate(hulls):
        lines.append(f"o piece{k}")
        lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in vertices]
        lines += [f"f {a + offset} {b + offset} {c + offset}" for a, b, c in faces]
        offset += len(vertices)
    path.write_text("\n".join(lines) + "\n")
