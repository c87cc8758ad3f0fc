"""The per-object entry point: prepare, stable poses, grasps, hinge collisions (SPEC §1-§5)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import trimesh

from gpnet_datagen.schemas.config import AnnotationConfig
from gpnet_datagen.schemas.errors import MeshError
from gpnet_datagen.schemas.records import (
    CollisionTable,
    GraspTable,
    HingeTable,
    ObjectAnnotation,
    SettleTable,
    StablePoseTable,
)
from gpnet_datagen.schemas.sources import SourceBundle
from gpnet_datagen.workers.grasps.antipodal import SampledGrasps, sample_grasps
from gpnet_datagen.workers.grasps.collision import CollisionBodies, Decompose, collision_bodies
from gpnet_datagen.workers.grasps.hinge import (
    free_regions,
    hinge_frames,
    object_collisions,
    table_collisions,
)
from gpnet_datagen.workers.hands.hand import HandModel
from gpnet_datagen.workers.hands.hand_collision import sweep_hand
from gpnet_datagen.workers.hands.hand_source import local_hand
from gpnet_datagen.workers.mesh.mesh_io import RawMesh, default_object_id, load_source
from gpnet_datagen.workers.mesh.prepare import PreparedMesh, prepare_mesh
from gpnet_datagen.workers.mesh.stable_poses import stable_poses
from gpnet_datagen.workers.physics.settle import RigidHull, settle_motion
from gpnet_datagen.workers.seeding import object_rng
from gpnet_datagen.workers.timing import timed

log = logging.getLogger(__name__)


def annotate_object(
    source: str | Path | trimesh.Trimesh | SourceBundle,
    config: AnnotationConfig,
    seed: int,
    object_id: str | None = None,
    clock: dict[str, float] | None = None,
    exact_pieces: bool = True,
    decomposer: Decompose | None = None,
    hand: HandModel | None = None,
) -> ObjectAnnotation:
    """Annotate one object; raise :class:`schemas.MeshError` if its mesh cannot be used.

    The same source, config and seed give identical arrays: every random draw comes from
    generators seeded by (seed, source checksum, stage). ``clock`` (optional) gathers the
    seconds of "prepare" (reading included), "stable_poses" (the settle and the collision
    bodies included), "sampling_epsilon", "collision_hinge" and "assemble" (validation).
    Without ``exact_pieces`` (a run without scenes), a mesh whose source pieces and hull do
    not stand in for it keeps no pieces ("deferred"); ``decomposer`` makes the decomposition
    where one is needed (a cache in front of :func:`workers.grasps.collision.decompose`).
    With a robot description as the gripper, ``hand`` is its model (made from the files the
    task carries); without one, it is read from ``config.gripper.hand``'s own location.
    """
    oid = object_id if object_id is not None else default_object_id(source)
    if hand is None and config.gripper.hand is not None:
        hand = local_hand(config.gripper.hand)
    with timed(clock, "prepare"):
        raw = load_source(source, oid)
        log.debug("%s: read %d faces from %s", oid, len(raw.faces), raw.source)
        prepared = prepare_mesh(raw, config.mesh, object_rng(seed, raw.checksum, "prepare"))
    mesh = prepared.mesh
    log.debug("%s: prepared, scale %.4g, %d faces", oid, prepared.scale, len(mesh.faces))

    with timed(clock, "stable_poses"):
        top = config.table.top_z
        T_world_object, probabilities = stable_poses(mesh, config.stable_poses, top, oid)
        log.debug("%s: %d stable poses", oid, len(probabilities))
        T_world_object, probabilities, settle = holding_poses(
            mesh, T_world_object, probabilities, config, oid
        )
        log.debug("%s: %d of %d poses hold", oid, settle.kept.sum(), len(settle))
        bodies = collision_bodies(
            mesh, prepared.convex_pieces, config.collision, oid, exact_pieces, decomposer
        )
    log.debug(
        "%s: %d %s pieces, %.2g m outside",
        oid,
        len(bodies.pieces),
        bodies.method,
        bodies.outward_error,
    )

    with timed(clock, "sampling_epsilon"):
        rng = object_rng(seed, raw.checksum, "grasps")
        widest = np.inf if hand is None else hand.opening_range[1] - 2 * config.gripper.clearance
        grasps = sample_grasps(mesh, config.sampling, config.force_closure, rng, widest)
    log.debug("%s: %d grasps", oid, len(grasps.epsilon))

    with timed(clock, "collision_hinge"):
        free = hinge_free(mesh, grasps.contacts, T_world_object, config, hand)
    with timed(clock, "assemble"):
        poses = (T_world_object, probabilities, settle)
        record = assemble_record(oid, raw, prepared, poses, bodies, grasps, free, config, seed)
    log.debug(
        "%s: %d of %d pose-grasps positive",
        oid,
        record.hinge.positive.sum(),
        record.hinge.positive.size,
    )
    return record


def holding_poses(
    mesh: trimesh.Trimesh,
    T_world_object: np.ndarray,
    probabilities: np.ndarray,
    config: AnnotationConfig,
    oid: str,
) -> tuple[np.ndarray, np.ndarray, SettleTable]:
    """The poses that hold when settled on the mesh's convex hull (SPEC §2a), their
    probabilities as they were (not renormalised), and every pose's settle; ``MeshError``
    when none holds."""
    poses = config.stable_poses
    if not poses.settle:
        nan = np.full(len(probabilities), np.nan)
        kept = np.ones(len(probabilities), dtype=bool)
        return (
            T_world_object,
            probabilities,
            SettleTable(probabilities=probabilities, moved=nan, turned=nan, kept=kept),
        )
    moved, turned = settle_motion(RigidHull.of(mesh), T_world_object, config.table.top_z, poses)
    holds = (moved <= poses.max_translation) & (turned <= poses.max_rotation_deg)
    if not holds.any():
        least = int(np.argmin(moved / poses.max_translation + turned / poses.max_rotation_deg))
        raise MeshError(
            f"none of its {len(holds)} quasi-static poses holds when its convex hull is settled "
            f"on the table (the least motion: {moved[least] * 1000:.1f} mm and "
            f"{turned[least]:.1f} degrees, of {poses.max_translation * 1000:g} mm and "
            f"{poses.max_rotation_deg:g} degrees allowed)",
            oid,
            "no_pose_holds",
        )
    settle = SettleTable(probabilities=probabilities, moved=moved, turned=turned, kept=holds)
    return T_world_object[holds], probabilities[holds], settle


def hinge_free(
    mesh: trimesh.Trimesh,
    contacts: np.ndarray,
    T_world_object: np.ndarray,
    config: AnnotationConfig,
    hand: HandModel | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Collision-free hinge orientations: (P, G, H) bool of object and table in each pose, and
    (G, H) bool of the object alone (tested once; the table per pose in closed form). The
    gripper is the box model, or ``hand`` opened to each grasp's width (SPEC §12)."""
    span = contacts[:, 1] - contacts[:, 0]
    width = np.linalg.norm(span, axis=-1)
    axes = span / width[:, None]
    frames = hinge_frames(contacts.mean(axis=1), axes, config.gripper.num_hinge_steps)
    swept = None if hand is None else sweep_hand(hand, width, config.gripper)
    self_blocked = object_collisions(mesh, frames, config.gripper, swept=swept)
    blocked = self_blocked[None] | table_collisions(
        frames, T_world_object, config.gripper, config.table.top_z, swept
    )
    return ~blocked, ~self_blocked


def assemble_record(
    oid: str,
    raw: RawMesh,
    prepared: PreparedMesh,
    poses: tuple[np.ndarray, np.ndarray, SettleTable],
    bodies: CollisionBodies,
    grasps: SampledGrasps,
    hinge: tuple[np.ndarray, np.ndarray],
    config: AnnotationConfig,
    seed: int,
) -> ObjectAnnotation:
    """The validated record of one object from its stages' results; ``poses`` is the kept
    poses' ``T_world_object`` (P, 4, 4), their probabilities (P,) and every pose's settle;
    ``hinge`` is :func:`hinge_free`'s (free (P, G, H), object_free (G, H))."""
    T_world_object, probabilities, settle = poses
    free, object_free = hinge
    mesh = prepared.mesh
    span = grasps.contacts[:, 1] - grasps.contacts[:, 0]
    widths = np.linalg.norm(span, axis=-1)
    medians, counts, full = free_regions(free, config.gripper.hinge_step_deg)
    collision_free = free.any(axis=-1)
    positive = collision_free & (grasps.epsilon >= config.force_closure.quality_threshold)[None]
    return ObjectAnnotation(
        object_id=oid,
        source=raw.source,
        checksum=raw.checksum,
        seed=seed,
        config_digest=config.digest(),
        scale=prepared.scale,
        source_scale=raw.source_scale,
        center_of_mass=prepared.center_of_mass,
        volume=float(mesh.volume),
        width=prepared.width,
        extent=prepared.extent,
        size_cap=prepared.size_cap,
        source_pieces=prepared.source_pieces,
        quality_threshold=config.force_closure.quality_threshold,
        vertices=mesh.vertices,
        faces=mesh.faces,
        stable_poses=StablePoseTable(transforms=T_world_object, probabilities=probabilities),
        dropped_poses=int((~settle.kept).sum()),
        settle=settle,
        collision=CollisionTable.from_pieces(
            bodies.pieces, bodies.method, bodies.outward_error, bodies.volume_ratio
        ),
        grasps=GraspTable(
            contacts=grasps.contacts,
            normals=grasps.normals,
            axes=span / widths[:, None],
            widths=widths,
            epsilon=grasps.epsilon,
        ),
        hinge=HingeTable(
            free=free,
            object_free=object_free,
            region_medians_deg=medians,
            region_counts=counts,
            full_circle=full,
            collision_free=collision_free,
            positive=positive,
            step_deg=config.gripper.hinge_step_deg,
        ),
    )
