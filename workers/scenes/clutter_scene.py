"""The per-scene entry point: compose from annotated objects, settle, and flag every
object's grasps in the scene (SPEC §9)."""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import replace

import fcl
import numpy as np
import trimesh

from gpnet_datagen.schemas.config import RunConfig
from gpnet_datagen.schemas.errors import MeshError, SceneError
from gpnet_datagen.schemas.records import CollisionTable, ObjectAnnotation
from gpnet_datagen.schemas.scenes import RemovedObject, SceneRecord
from gpnet_datagen.workers.grasps.hinge import mesh_bvh
from gpnet_datagen.workers.hands.hand import HandModel
from gpnet_datagen.workers.hands.hand_source import local_hand
from gpnet_datagen.workers.scenes.compose import compose_scene
from gpnet_datagen.workers.scenes.furniture import Unit, draw_kind, draw_unit, open_table
from gpnet_datagen.workers.scenes.scene_grasps import scene_free
from gpnet_datagen.workers.scenes.scene_objects import SceneObject
from gpnet_datagen.workers.seeding import object_rng, scene_checksum
from gpnet_datagen.workers.timing import timed


def scene_object(record: ObjectAnnotation) -> SceneObject:
    """What composing needs of an annotation, its first body the mesh's convex hull with the
    solid's own inertia (SPEC §11a): the mesh, its stable poses, its mass properties."""
    mesh = trimesh.Trimesh(record.vertices, record.faces, process=False)
    return replace(
        SceneObject.of_mesh(
            record.object_id,
            mesh,
            record.stable_poses.transforms,
            record.stable_poses.probabilities,
        ),
        volume=record.volume,
    )


Pieces = Callable[[ObjectAnnotation], CollisionTable]


def record_pieces(record: ObjectAnnotation) -> CollisionTable:
    """The annotation's own exact pieces; raises :class:`MeshError` where it deferred them
    and no maker of pieces is given."""
    if record.collision.method == "deferred":
        raise MeshError(
            "its exact pieces were deferred and no collision cache makes them here",
            record.object_id,
            "collision_body_inexact",
        )
    return record.collision


class AnnotatedObjects:
    """The annotations scenes draw from, each read through ``load`` once and kept with its
    :class:`SceneObject` (whose pieces' hulls are the costly part of composing), so that the
    scenes a worker composes one after another do not read or rebuild the same object again.
    Holds the ``limit`` objects used last. Records in a store never change once committed:
    one instance serves one store."""

    def __init__(
        self,
        load: Callable[[str], ObjectAnnotation],
        limit: int = 32,
        pieces: Pieces = record_pieces,
    ) -> None:
        self.load, self.limit, self.pieces = load, limit, pieces
        self._kept: OrderedDict[str, tuple[ObjectAnnotation, SceneObject]] = OrderedDict()
        self._exact: dict[str, SceneObject | MeshError] = {}
        self._bvhs: dict[str, fcl.BVHModel] = {}
        self.decomposed = 0  # objects whose pieces were asked for (made or read)
        self.decompose_cpu = 0.0  # process seconds spent getting them
        # per object asked: (process seconds, the MeshError's reason or "pieces")
        self.asked: dict[str, tuple[float, str]] = {}

    def bvh(self, oid: str) -> fcl.BVHModel:
        """Object ``oid``'s mesh as a python-fcl BVH of its triangles, made once while the
        object is kept (the scene grasps' test against it as a neighbour)."""
        record = self.record(oid)
        if oid not in self._bvhs:
            self._bvhs[oid] = mesh_bvh(
                trimesh.Trimesh(record.vertices, record.faces, process=False)
            )
        for gone in set(self._bvhs) - set(self._kept):
            del self._bvhs[gone]
        return self._bvhs[oid]

    def exact(self, oid: str) -> SceneObject:
        """Object ``oid`` with its exact pieces as its body (``pieces`` of its annotation:
        its own, or made through a collision cache), kept once made; raises
        :class:`MeshError` where none hold the bound."""
        if oid not in self._exact:
            record, first = self._entry(oid)
            self.decomposed += 1
            started = time.process_time()
            try:
                table = self.pieces(record)
                self._exact[oid] = first.with_pieces(table.pieces(), table.outward_error)
            except MeshError as err:
                self._exact[oid] = err
            finally:
                spent = time.process_time() - started
                self.decompose_cpu += spent
                made = self._exact.get(oid)
                outcome = str(made.reason) if isinstance(made, MeshError) else "pieces"
                self.asked[oid] = (spent, outcome)
        kept = self._exact[oid]
        if isinstance(kept, MeshError):
            raise kept
        return kept

    def known(self, oid: str) -> bool | None:
        """Whether object ``oid`` has an exact body (None: not asked yet here)."""
        if oid not in self._exact:
            return None
        return not isinstance(self._exact[oid], MeshError)

    def record(self, oid: str) -> ObjectAnnotation:
        """The annotation of object ``oid``."""
        return self._entry(oid)[0]

    def scene_object(self, oid: str) -> SceneObject:
        """What composing needs of object ``oid`` (the same instance while it is kept)."""
        return self._entry(oid)[1]

    def _entry(self, oid: str) -> tuple[ObjectAnnotation, SceneObject]:
        if oid in self._kept:
            self._kept.move_to_end(oid)
        else:
            record = self.load(oid)
            self._kept[oid] = (record, scene_object(record))
            while len(self._kept) > self.limit:
                self._kept.popitem(last=False)
        return self._kept[oid]


def draw_support(scene_id: str, config: RunConfig, seed: int) -> Unit:
    """The scene's support: the open table, or a furniture unit (SPEC §10) drawn from its own
    generator, so that table scenes do not depend on the furniture config. A unit left with no
    region or no visible board is drawn again."""
    furniture, scenes = config.furniture, config.scenes
    rng = object_rng(seed, scene_checksum(scene_id), "support")
    kind = draw_kind(furniture, rng)  # the first draw: support_kind repeats it
    if kind == "table":
        return open_table(config.annotation.table.top_z, scenes.region_center, scenes.region_size)
    error: SceneError | None = None
    for _ in range(furniture.unit_draws):
        try:
            return draw_unit(
                kind,
                furniture,
                config.scenes.region_size,
                config.scenes.erosion,
                rng,
                cameras=config.cameras,
            )
        except SceneError as err:
            error = err
    assert error is not None
    raise error


def support_kind(scene_id: str, config: RunConfig, seed: int) -> str:
    """The kind of support :func:`draw_support` draws for the scene (without the unit)."""
    return draw_kind(config.furniture, object_rng(seed, scene_checksum(scene_id), "support"))


def build_scene(
    scene_id: str,
    object_ids: Sequence[str],
    objects: AnnotatedObjects,
    config: RunConfig,
    seed: int,
    clock: dict[str, float] | None = None,
    hand: HandModel | None = None,
) -> tuple[SceneRecord, list[ObjectAnnotation]]:
    """The scene ``scene_id`` drawn from ``object_ids`` (annotated objects, read through
    ``objects``) and the annotations of its objects in scene order; raises
    :class:`SceneError` when no draw leaves enough objects standing.

    The same seed, id, objects and config give the same record, whatever ran before.
    ``clock`` (optional) gathers the seconds of "compose_settle" (support, placement and
    physics, with any reading of ``objects``) and "scene_grasps". ``hand`` is the gripper's
    robot description where the config names one (read from its location if not given)."""
    if hand is None and config.annotation.gripper.hand is not None:
        hand = local_hand(config.annotation.gripper.hand)
    table_z = config.annotation.table.top_z
    with timed(clock, "compose_settle"):
        unit = draw_support(scene_id, config, seed)
        rng = object_rng(seed, scene_checksum(scene_id), "compose")
        composition = compose_scene(
            list(object_ids),
            objects.scene_object,
            config.scenes,
            table_z,
            rng,
            support=unit,
            headroom=config.furniture.headroom,
            table_size=config.render.table_size,
            exact=objects.exact,
            bound=config.annotation.collision.max_outward_error,
            known=objects.known,
        )
    records = [objects.record(oid) for oid in composition.object_ids]
    with timed(clock, "scene_grasps"):
        free = scene_free(
            records,
            composition.T_world_object,
            config.annotation.gripper,
            unit.surface_z,
            unit.boxes if len(unit.boxes) else None,
            config.furniture.wrist_size,
            hand,
            bvh_of=lambda k: objects.bvh(composition.object_ids[k]),
        )
    positive = [
        f.any(axis=-1) & (r.grasps.epsilon >= r.quality_threshold)
        for f, r in zip(free, records, strict=True)
    ]
    sizes = [len(f) for f in free]
    scene = SceneRecord(
        scene_id=scene_id,
        seed=seed,
        mode=composition.mode,
        requested=composition.requested,
        redraws=composition.redraws,
        hull_redraws=composition.hull_redraws,
        removed=tuple(RemovedObject(object_id=o, reason=r) for o, r in composition.removed),
        support=unit.kind,
        support_z=unit.surface_z,
        support_headroom=None if math.isinf(unit.headroom) else unit.headroom,
        support_params=unit.params,
        support_boxes=unit.boxes,
        region_center=unit.region_center,
        region_size=unit.region_size,
        step_deg=config.annotation.gripper.hinge_step_deg,
        object_ids=composition.object_ids,
        T_world_object=composition.T_world_object,
        grasp_offsets=np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
        free=np.concatenate(free),
        positive=np.concatenate(positive),
        bodies=composition.bodies,
        contact_errors=composition.contact_errors,
    )
    return scene, records
