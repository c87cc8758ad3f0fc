"""The scene part of ``datagen bench`` (SPEC §9): arranged scenes of catalogue objects through
every stage, timed by phase, beside the same run's single-object figures.

Each phase calls what the pipeline calls (``datagen.task.process_scene``): the lines of
``workers.scene.build_scene`` and ``render.scene_views.render_scene_views`` are repeated here
only so that their stages can be timed apart. The objects a scene draws are annotated when it
first draws them, once each, and that annotation counts towards the scenes' core-seconds.
"""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from gpnet_datagen.render.cameras import sample_camera
from gpnet_datagen.render.depth import RayCastRenderer
from gpnet_datagen.render.labels import scene_labels
from gpnet_datagen.render.scene import Scene
from gpnet_datagen.render.scene_views import placed_grasps, scene_cameras, scene_mesh
from gpnet_datagen.schemas.config import RunConfig
from gpnet_datagen.schemas.errors import SceneError
from gpnet_datagen.schemas.records import ObjectAnnotation
from gpnet_datagen.schemas.scenes import RemovedObject, SceneRecord
from gpnet_datagen.schemas.views import ViewRecord
from gpnet_datagen.storage.layout import scene_id
from gpnet_datagen.storage.writer import create_store, write_scene
from gpnet_datagen.workers.annotate import annotate_object
from gpnet_datagen.workers.compose import Composition, compose_scene
from gpnet_datagen.workers.scene import scene_object
from gpnet_datagen.workers.scene_grasps import scene_free
from gpnet_datagen.workers.seeding import object_rng, scene_checksum

SCENE_PHASES = (
    "annotate",
    "compose_settle",
    "scene_grasps",
    "render",
    "labels",
    "validate_write",
)
# the single-object phases (datagen.bench.PHASES) that do the same work for one object
OBJECT_PHASES = {
    "annotate": ("prepare", "stable_poses", "sampling_epsilon", "collision_hinge"),
    "render": ("render",),
    "labels": ("label_projection",),
    "validate_write": ("validate_write",),
}


def arranged(config: RunConfig) -> RunConfig:
    """``config`` with arranged scenes (SPEC §9), its other scene settings as given."""
    scenes = config.scenes.model_copy(update={"mode": "arranged"})
    return config.model_copy(update={"scenes": scenes})


class Annotations:
    """The objects at ``paths`` annotated on first use, each once, as ``load`` for a scene;
    ``seconds`` (wall) and ``cpu`` (process) spent annotating."""

    def __init__(self, paths: list[Path], config: RunConfig, seed: int) -> None:
        self.paths = {p.parent.name: p for p in paths}
        self.config, self.seed = config, seed
        self.records: dict[str, ObjectAnnotation] = {}
        self.seconds = self.cpu = 0.0

    def load(self, oid: str) -> ObjectAnnotation:
        if oid not in self.records:
            clock, cpu = time.perf_counter(), time.process_time()
            path, a = self.paths[oid], self.config.annotation
            self.records[oid] = annotate_object(path, a, self.seed, object_id=oid)
            self.seconds += time.perf_counter() - clock
            self.cpu += time.process_time() - cpu
        return self.records[oid]


def scene_bench(paths: list[Path], config: RunConfig, folder: Path, count: int, seed: int = 0):
    """``count`` arranged scenes (ids as a run's) drawn from the objects at ``paths``, timed;
    returns the figures: scene views per core-second with annotation counted, the settle
    (wall seconds of ``compose_scene``) per scene, and seconds per phase."""
    config = arranged(config)
    store = create_store(folder / "scenes.zarr", config, seed)
    objects = Annotations(paths, config, seed)
    t = dict.fromkeys(SCENE_PHASES, 0.0)
    settled: list[tuple[float, Composition]] = []
    views, failed = 0, 0
    cpu, wall = time.process_time(), time.perf_counter()
    for i in range(count):
        sid = scene_id(i)
        annotating, clock = objects.seconds, time.perf_counter()
        try:
            composition: Composition | None = compose(
                sid, sorted(objects.paths), objects.load, config, seed
            )
        except SceneError:
            composition = None
        # the objects first drawn in this scene are annotated inside compose: timed apart
        seconds = time.perf_counter() - clock - (objects.seconds - annotating)
        t["compose_settle"] += seconds
        if composition is None:
            failed += 1
            continue
        settled.append((seconds, composition))
        views += scene_views(sid, composition, objects.load, config, seed, store, t)
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    if not settled:
        raise SceneError(f"none of the {count} bench scenes was composed: nothing to measure")
    t["annotate"] = objects.seconds
    rates = views / cpu, views / (cpu - objects.cpu)
    out = figures(t, rates, views, settled, failed, len(objects.records), config)
    return out | {"cpu_seconds": cpu, "seconds": wall}


def compose(sid: str, object_ids: list[str], load, config: RunConfig, seed: int) -> Composition:
    """``build_scene``'s draw: the scene's generator, its objects as compose needs them."""
    rng = object_rng(seed, scene_checksum(sid), "compose")
    support_z = config.annotation.table.top_z
    return compose_scene(
        object_ids, lambda oid: scene_object(load(oid)), config.scenes, support_z, rng
    )


def scene_views(
    sid: str,
    composition: Composition,
    load,
    config: RunConfig,
    seed: int,
    store: Any,
    t: dict[str, float],
) -> int:
    """The rest of the scene's pipeline, each stage's seconds added to ``t``: grasp flags in
    the scene, views rendered and labelled, validated and written; the views written."""
    clock = time.perf_counter()
    records = [load(oid) for oid in composition.object_ids]
    scene = scene_record(sid, composition, records, config, seed)
    t["scene_grasps"], clock = t["scene_grasps"] + time.perf_counter() - clock, time.perf_counter()
    mesh, face_instance = scene_mesh(records, scene.T_world_object)
    world = Scene(mesh, np.eye(4), scene.support_z, config.render.table_size, face_instance)
    objects = placed_grasps(scene, records)
    bounds = scene_cameras(config.scenes, config.cameras)
    renderer = RayCastRenderer()
    t["render"] += time.perf_counter() - clock
    views = []
    for view_index in range(config.scenes.views_per_scene):
        clock = time.perf_counter()
        rng = object_rng(seed, scene_checksum(sid), f"view/{view_index}")
        camera = sample_camera(bounds, rng, np.asarray(scene.region_center), scene.support_z)
        depth, instance = renderer.render_instances(world, camera)
        t["render"], clock = t["render"] + time.perf_counter() - clock, time.perf_counter()
        labels, dropped = scene_labels(objects, camera, depth, instance, config.render)
        t["labels"], clock = t["labels"] + time.perf_counter() - clock, time.perf_counter()
        views.append(
            ViewRecord(
                object_id=sid,
                pose_index=0,
                view_index=view_index,
                depth=depth,
                instance=instance,
                intrinsics=camera.intrinsics,
                T_world_camera=camera.T_world_camera,
                labels=labels,
                depth_rule_dropped=dropped,
            )
        )
        t["validate_write"] += time.perf_counter() - clock
    clock = time.perf_counter()
    write_scene(store, scene, views)
    t["validate_write"] += time.perf_counter() - clock
    return len(views)


def scene_record(
    sid: str,
    composition: Composition,
    records: list[ObjectAnnotation],
    config: RunConfig,
    seed: int,
) -> SceneRecord:
    """``build_scene``'s record of a composition: every object's grasp flags in the scene."""
    support_z, scenes = config.annotation.table.top_z, config.scenes
    free = scene_free(records, composition.T_world_object, config.annotation.gripper, support_z)
    positive = [
        f.any(axis=-1) & (r.grasps.epsilon >= r.quality_threshold)
        for f, r in zip(free, records, strict=True)
    ]
    sizes = [len(f) for f in free]
    return SceneRecord(
        scene_id=sid,
        seed=seed,
        mode=composition.mode,
        requested=composition.requested,
        redraws=composition.redraws,
        removed=tuple(RemovedObject(object_id=o, reason=r) for o, r in composition.removed),
        support_z=support_z,
        region_center=scenes.region_center,
        region_size=scenes.region_size,
        step_deg=config.annotation.gripper.hinge_step_deg,
        object_ids=composition.object_ids,
        T_world_object=composition.T_world_object,
        grasp_offsets=np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
        free=np.concatenate(free),
        positive=np.concatenate(positive),
    )


def figures(t, rates, views, settled, failed, annotated, config: RunConfig) -> dict:
    """The figures of :func:`scene_bench` from its phase seconds ``t``, (views per core-second
    with and without annotation) ``rates`` and the (settle seconds, composition) of each
    scene composed."""
    total, scenes = sum(t.values()), len(settled)
    settle = [seconds for seconds, _ in settled]
    compositions = [c for _, c in settled]
    removed = Counter(reason for c in compositions for _, reason in c.removed)
    return {
        "views_per_core_second": rates[0],
        "views_per_core_second_without_annotation": rates[1],
        "settle_seconds_mean": float(np.mean(settle)),
        "settle_seconds_max": float(np.max(settle)),
        "settle_steps_mean": float(np.mean([c.settle_steps for c in compositions])),
        "objects_per_scene_mean": float(np.mean([len(c.object_ids) for c in compositions])),
        "objects_requested_mean": float(np.mean([c.requested for c in compositions])),
        "objects_removed": dict(removed),
        "objects_range": list(config.scenes.arranged_objects),
        "objects_annotated": annotated,
        "annotate_seconds_per_object": t["annotate"] / max(annotated, 1),
        "scenes": len(settle),
        "scenes_failed": failed,
        "views": views,
        "phases": {
            k: {
                "seconds": v,
                "share": v / total,
                "ms_per_view": 1e3 * v / max(views, 1),
                "seconds_per_scene": v / scenes,
            }
            for k, v in t.items()
        },
    }


def print_scenes(s: dict, f: dict) -> None:
    """The scene figures ``s`` beside the single-object figures ``f`` of the same run."""
    rate, base = s["views_per_core_second"], f["views_per_core_second"]
    annotate = sum(f["phases"][k]["seconds_per_object"] for k in OBJECT_PHASES["annotate"])
    rows = [
        ("scene views per core-second", f"{rate:.1f}", f">= 20 ({rate / base:.2f}x objects')"),
        (
            "  without annotation",
            f"{s['views_per_core_second_without_annotation']:.1f}",
            "each further scene of annotated objects",
        ),
        (
            "  annotation per object",
            f"{s['annotate_seconds_per_object']:.2f} s",
            f"{s['annotate_seconds_per_object'] / annotate:.2f}x objects' {annotate:.2f} s",
        ),
        (
            "settle per scene, mean / max",
            f"{s['settle_seconds_mean']:.2f} / {s['settle_seconds_max']:.2f} s",
            f"{s['settle_steps_mean']:.0f} physics steps a scene, placement included",
        ),
    ]
    low, high = s["objects_range"]
    print(
        f"\n{s['scenes']} arranged scenes ({s['scenes_failed']} not composed), {s['views']} "
        f"views, {s['objects_per_scene_mean']:.1f} objects a scene ({low}-{high}), "
        f"{s['objects_annotated']} objects annotated once; {s['seconds']:.0f} s"
    )
    removed = ", ".join(f"{n} {reason}" for reason, n in s["objects_removed"].items())
    print(
        f"  {s['objects_requested_mean']:.1f} objects drawn a scene; removed: {removed or 'none'}"
    )
    for name, value, target in rows:
        print(f"{name:<36}{value:>20}   {target}")
    print(
        f"\n{'scene phase':<20}{'share':>8}{'ms/view':>10}{'s/scene':>10}"
        f"{'object':>10}{'x object':>9}"
    )
    for name, p in s["phases"].items():
        line = (
            f"{name:<20}{p['share']:>8.1%}{p['ms_per_view']:>10.2f}{p['seconds_per_scene']:>10.3f}"
        )
        if name in OBJECT_PHASES and name != "annotate":
            theirs = sum(f["phases"][k]["ms_per_view"] for k in OBJECT_PHASES[name])
            line += f"{theirs:>10.2f}{p['ms_per_view'] / max(theirs, 1e-9):>8.1f}x"
        print(line)
    print("object = the same run's single-object phase, ms per view")
