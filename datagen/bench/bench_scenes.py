"""The scene part of ``datagen bench`` (SPEC §9): arranged scenes of catalogue objects through
every stage, timed by phase, beside the same run's single-object figures.

Each scene goes through what a run's task calls (``datagen.task.process_scene``):
``workers.scenes.clutter_scene.build_scene``, ``render.views.render_scene_views`` and
``storage.writer.write_scene``, whose phase clocks time their stages apart. The objects a scene
draws are annotated when it first draws them, once each, and that annotation counts towards
the scenes' core-seconds. As a run's task, the annotation defers the exact pieces and a scene
makes them only for the objects whose hull its contact certificate does not prove (SPEC §11a),
through a collision cache the bench starts cold; their seconds count in the scene's settle.
"""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path

import numpy as np
from zarr.abc.store import Store

from gpnet_datagen.datagen.bench.bench_pipeline import bench_id
from gpnet_datagen.datagen.collision_pieces import exact_collision
from gpnet_datagen.render.views import render_scene_views
from gpnet_datagen.schemas.config import RunConfig
from gpnet_datagen.schemas.errors import MeshError, SceneError
from gpnet_datagen.schemas.records import ObjectAnnotation
from gpnet_datagen.schemas.scenes import SceneRecord
from gpnet_datagen.storage.layout import scene_id
from gpnet_datagen.storage.store import open_store
from gpnet_datagen.storage.writer import create_store, write_scene
from gpnet_datagen.workers.annotate import annotate_object
from gpnet_datagen.workers.scenes.clutter_scene import AnnotatedObjects, build_scene
from gpnet_datagen.workers.timing import timed

SCENE_PHASES = (
    "annotate",
    "compose_settle",
    "scene_grasps",
    "render",
    "labels",
    "validate_write",
)
# the single-object phases (datagen.bench.bench_pipeline.PHASES) that do the same work for one
# object
OBJECT_PHASES = {
    "annotate": ("prepare", "stable_poses", "sampling_epsilon", "collision_hinge"),
    "render": ("render",),
    "labels": ("label_projection",),
    "validate_write": ("validate_write",),
}


def arranged(config: RunConfig, mode: str = "arranged") -> RunConfig:
    """``config`` with arranged scenes (SPEC §9; or ``mode``), its other scene settings as
    given."""
    scenes = config.scenes.model_copy(update={"mode": mode})
    return config.model_copy(update={"scenes": scenes})


class Annotations:
    """The objects at ``paths`` annotated on first use, each once, as ``load`` for a scene;
    ``seconds`` (wall) and ``cpu`` (process) spent annotating. ``annotated`` serves them to
    scenes as a worker does (:class:`workers.scenes.clutter_scene.AnnotatedObjects`), the
    exact pieces a scene asks for through the collision ``caches`` (none: made each time)."""

    def __init__(
        self, paths: list[Path], config: RunConfig, seed: int, caches: list[Store] | None = None
    ) -> None:
        self.paths = {bench_id(p): p for p in paths}
        self.config, self.seed = config, seed
        self.records: dict[str, ObjectAnnotation] = {}
        self.seconds = self.cpu = 0.0
        collision = config.annotation.collision
        self.annotated = AnnotatedObjects(
            self.load,
            limit=max(32, len(self.paths)),
            pieces=lambda record: exact_collision(record, collision, caches or []),
        )

    def load(self, oid: str) -> ObjectAnnotation:
        if oid not in self.records:
            clock, cpu = time.perf_counter(), time.process_time()
            path, a = self.paths[oid], self.config.annotation
            try:
                self.records[oid] = annotate_object(
                    path, a, self.seed, object_id=oid, exact_pieces=False
                )
            finally:  # a refused object's seconds count too: a run pays them as well
                self.seconds += time.perf_counter() - clock
                self.cpu += time.process_time() - cpu
        return self.records[oid]

    def keep_usable(self) -> dict[str, str]:
        """Annotate every object now and keep only those that can be (a run commits the
        others as failed and composes no scene with them): their reasons, by object id."""
        refused = {}
        for oid in list(self.paths):
            try:
                self.load(oid)
            except MeshError as err:
                refused[oid] = f"{err.reason}: {err.message}"
                del self.paths[oid]
        return refused


def scene_bench(
    paths: list[Path],
    config: RunConfig,
    folder: Path,
    count: int,
    seed: int = 0,
    support: str = "table",
    objects: Annotations | None = None,
    name: str | None = None,
    mode: str = "arranged",
):
    """``count`` arranged scenes (ids as a run's) on ``support`` drawn from the objects at
    ``paths``, through ``build_scene``, ``render_scene_views`` and ``write_scene`` with their
    phase clocks; returns the figures: scene views per core-second with annotation counted,
    the settle (wall seconds of support, placement and physics) per scene, seconds per
    phase. ``objects`` shares the annotations of an earlier call (only the objects it has not
    annotated yet count here). The store is ``scenes-<name>.zarr`` in ``folder`` (``name``
    defaults to the support). ``mode`` "piled" or "mixed" composes those scenes instead."""
    config = arranged(config, mode)
    config = config.model_copy(
        update={"furniture": config.furniture.model_copy(update={"support": support})}
    )
    store = create_store(folder / f"scenes-{name or support}.zarr", config, seed)
    objects = objects or Annotations(paths, config, seed)
    annotated, annotating, annotating_cpu = len(objects.records), objects.seconds, objects.cpu
    t = dict.fromkeys(SCENE_PHASES, 0.0)
    settled: list[tuple[float, SceneRecord]] = []
    views, failed = 0, 0
    cpu, wall = time.process_time(), time.perf_counter()
    for i in range(count):
        sid = scene_id(i)
        before = objects.seconds
        clock: dict[str, float] = {}
        try:
            scene, records = build_scene(
                sid, sorted(objects.paths), objects.annotated, config, seed, clock
            )
        except SceneError:
            failed += 1
            continue
        # the objects first drawn in this scene are annotated inside its composition
        settle = clock["compose_settle"] - (objects.seconds - before)
        rendered = render_scene_views(
            scene,
            records,
            config.cameras,
            config.scenes,
            config.render,
            seed,
            config.furniture,
            clock,
        )
        with timed(clock, "write"):
            write_scene(store, scene, rendered)
        settled.append((settle, scene))
        views += len(rendered)
        t["compose_settle"] += settle
        for name in ("scene_grasps", "render", "labels"):
            t[name] += clock[name]
        t["validate_write"] += clock["validate"] + clock["write"]
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    if not settled:
        raise SceneError(f"none of the {count} bench scenes was composed: nothing to measure")
    t["annotate"] = objects.seconds - annotating
    rates = views / cpu, views / (cpu - (objects.cpu - annotating_cpu))
    out = figures(t, rates, views, settled, failed, len(objects.records) - annotated, config)
    return out | {
        "cpu_seconds": cpu,
        "seconds": wall,
        "support": support,
        "sunk_scenes": sunk_scenes([s for _, s in settled], objects.records, config),
    }


def sunk_scenes(
    scenes: list[SceneRecord], records: dict[str, ObjectAnnotation], config: RunConfig
) -> int:
    """How many of ``scenes`` fail ``validate``'s sink check (a mesh's triangles more than
    1 mm into the support or another placed mesh)."""
    from gpnet_datagen.storage.checks.sink import scene_depths
    from gpnet_datagen.storage.checks.validate import SUNK_TOLERANCE

    meshes = {oid: (r.vertices, r.faces) for oid, r in records.items()}
    sunk = 0
    for scene in scenes:
        into_support, into_others = scene_depths(scene, meshes, config.render.table_size)
        sunk += int(
            max(into_support.max(initial=0.0), into_others.max(initial=0.0)) > SUNK_TOLERANCE
        )
    return sunk


def scan_scene_bench(paths: list[Path], config: RunConfig, folder: Path, count: int) -> dict:
    """``count`` scenes of the scan-like meshes at ``paths``, arranged and piled ("mixed"),
    through :func:`scene_bench`, every object annotated first (its CPU counted) and the exact
    pieces made only where a scene's certificate asks for them, through a collision cache made
    new in ``folder`` (cold: every decomposition, made or failed, is paid once here and read
    from it after); the figures of
    :func:`scene_bench` with the annotation counted in ``views_per_core_second`` (and, in
    ``views_per_core_second_warm_cache``, without the decompositions' CPU, which a collision
    cache serves every later run), the objects refused (by id), the annotation's CPU-seconds
    per object, the objects whose pieces were asked for and their CPU-seconds (in all, and
    per object with what came of it: "pieces" or the failure's reason)."""
    mixed = arranged(config, "mixed")
    cache = folder / "collision-cache.zarr"
    if cache.exists():
        raise ValueError(f"{cache} exists: the bench's collision cache must start cold")
    objects = Annotations(paths, mixed, 0, [open_store(str(cache))])
    refused = objects.keep_usable()  # annotated here: their CPU counted below
    out = scene_bench(paths, config, folder, count, objects=objects, name="scans", mode="mixed")
    made = objects.annotated.decompose_cpu
    cpu = out["cpu_seconds"] + objects.cpu
    return out | {
        "views_per_core_second": out["views"] / cpu,
        "views_per_core_second_warm_cache": out["views"] / (cpu - made),
        "annotate_seconds_per_object": objects.cpu / len(paths),
        "refused": refused,
        "objects_decomposed": objects.annotated.decomposed,
        "decompose_cpu_seconds": made,
        "decompositions": {
            oid: {"cpu_seconds": spent, "outcome": outcome}
            for oid, (spent, outcome) in sorted(objects.annotated.asked.items())
        },
    }


def figures(t, rates, views, settled, failed, annotated, config: RunConfig) -> dict:
    """The figures of :func:`scene_bench` from its phase seconds ``t``, (views per core-second
    with and without annotation) ``rates`` and the (settle seconds, composition) of each
    scene composed; ``redraws`` the draws rejected in all, ``hull_redraws`` those of them
    placed again by the hull rule (an object on its own hull's bridge: ``scenes.hull_redraws``)
    rather than decomposed."""
    total, scenes = sum(t.values()), len(settled)
    settle = [seconds for seconds, _ in settled]
    compositions = [c for _, c in settled]
    removed = Counter(r.reason for c in compositions for r in c.removed)
    bodies = Counter(b for c in compositions for b in c.bodies)
    by_object: dict[str, Counter[str]] = {}
    for c in compositions:
        for oid, body in zip(c.object_ids, c.bodies, strict=True):
            by_object.setdefault(oid, Counter())[body] += 1
    placed = sum(bodies.values())
    errors = [e for c in compositions for e in c.contact_errors]
    return {
        "bodies": dict(bodies),
        "bodies_by_object": {oid: dict(n) for oid, n in sorted(by_object.items())},
        "pieces_share": bodies["pieces"] / max(placed, 1),
        "contact_error_max_mm": 1e3 * max(errors, default=0.0),
        "modes": dict(Counter(c.mode for c in compositions)),
        "views_per_core_second": rates[0],
        "views_per_core_second_without_annotation": rates[1],
        "settle_seconds_mean": float(np.mean(settle)),
        "settle_seconds_max": float(np.max(settle)),
        "objects_per_scene_mean": float(np.mean([len(c.object_ids) for c in compositions])),
        "objects_requested_mean": float(np.mean([c.requested for c in compositions])),
        "objects_removed": dict(removed),
        "redraws": sum(c.redraws for c in compositions),
        "hull_redraws": sum(c.hull_redraws for c in compositions),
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
        ("scene views per core-second", f"{rate:.1f}", f">= 40 ({rate / base:.2f}x objects')"),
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
            "support, placement and physics",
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


def print_units(units: dict[str, dict], table: dict) -> None:
    """Scene views per core-second on each furniture unit against the open table's, the
    annotation left out (the units reuse the table scenes' annotations)."""
    base = table["views_per_core_second_without_annotation"]
    print(f"\n{'support':<12}{'scenes':>8}{'views/core-s*':>14}{'x table':>9}{'render ms':>11}")
    print(
        f"{'table':<12}{table['scenes']:>8}{base:>14.1f}{1.0:>9.2f}"
        f"{table['phases']['render']['ms_per_view']:>11.1f}"
    )
    for kind, s in units.items():
        rate = s["views_per_core_second_without_annotation"]
        print(
            f"{kind:<12}{s['scenes']:>8}{rate:>14.1f}{rate / base:>9.2f}"
            f"{s['phases']['render']['ms_per_view']:>11.1f}"
        )
    print("* scene views per core-second, annotation left out")
