"""Summary figures of a store."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

from gpnet_datagen.schemas.manifest import RunManifest
from gpnet_datagen.storage.checks.data_digest import data_digest
from gpnet_datagen.storage.layout import COMMITS, OBJECTS, SCENES, group_attributes, scene_path
from gpnet_datagen.storage.reader import check_schema, read_commits
from gpnet_datagen.storage.store import get_bytes, get_many, list_prefix, open_store, size_of
from gpnet_datagen.storage.writer import read_manifest


def store_info(
    url: str | Path, with_digest: bool = False, **storage_options: Any
) -> dict[str, Any]:
    """Counts over the committed objects and scenes, with exactly the keys ``datagen info
    --json`` prints (``views``, ``label_rows``, ``positive_rows`` count objects' views only),
    the software that made the store and, ``with_digest``, its :func:`data_digest` (which
    reads every byte)."""
    store = open_store(url, read_only=True, **storage_options)
    manifest = read_manifest(store)
    if manifest is not None:
        check_schema(url, manifest)  # another layout's commits would read as none
    everything = read_commits(store)
    commits = [c for c in everything if c.kind == "object"]
    ok = [c for c in commits if c.status == "ok"]
    failed = [c for c in commits if c.status == "failed"]
    scenes = [c for c in everything if c.kind == "scene"]
    composed = [c for c in scenes if c.status == "ok"]
    views = sum(c.views for c in ok)
    scene_views = sum(c.views for c in composed)
    total = size_of(store)
    return {
        "objects_ok": len(ok),
        "objects_failed": len(failed),
        "failures": [{"object": c.id, "reason": c.reason} for c in failed],
        "stable_poses": sum(c.stable_poses for c in ok),
        "dropped_poses": sum(c.dropped_poses for c in ok),
        "capped_objects": sum(c.size_cap < 1.0 for c in ok),
        "object_extent_m": _spread([c.extent for c in ok if c.extent > 0]),
        "grasps": sum(c.grasps for c in ok),
        "views": views,
        "label_rows": sum(c.label_rows for c in ok),
        "positive_rows": sum(c.positive_rows for c in ok),
        "depth_rule_dropped": sum(c.depth_rule_dropped for c in ok),
        "scenes": len(composed),
        "scenes_failed": len(scenes) - len(composed),
        "scene_failures": [
            {"scene": c.id, "reason": c.reason} for c in scenes if c.status == "failed"
        ],
        "scene_supports": {
            kind: sum(c.support == kind for c in composed)
            for kind in sorted({c.support for c in composed})
        },
        "scene_objects": sum(len(c.object_ids) for c in composed),
        **_bodies(store, composed),
        "scene_views": scene_views,
        "scene_label_rows": sum(c.label_rows for c in composed),
        "scene_positive_rows": sum(c.positive_rows for c in composed),
        "bytes": total,
        "bytes_per_view": total / (views + scene_views) if views + scene_views else 0.0,
        "gripper": _gripper(manifest),
        "software": _software(manifest),
    } | ({"data_sha256": data_digest(url, **storage_options)} if with_digest else {})


def _bodies(store: Any, composed: list[Any]) -> dict[str, Any]:
    """What the clutter scenes' objects settled as (SPEC §11a), from their scene groups'
    attributes: ``scene_bodies`` the objects per body ("hull": proven by the contact
    certificate, "pieces": exact pieces; "unrecorded": a store made before the certificate)
    and ``scene_contact_error_mm`` the certificate's worst contact distance, mm."""
    bodies: Counter[str] = Counter()
    worst = 0.0
    for commit in composed:
        raw = get_bytes(store, f"{scene_path(commit.id)}/zarr.json") or b"{}"
        try:
            scenes = group_attributes(raw).get("scenes", [])
        except ValueError:  # validate reports it; the counts go on
            scenes = []
        for scene in scenes:
            recorded = scene.get("bodies", [])
            bodies.update(recorded or ["unrecorded"] * len(scene.get("object_ids", [])))
            worst = max([worst, *scene.get("contact_errors", [])])
    return {"scene_bodies": dict(sorted(bodies.items())), "scene_contact_error_mm": 1e3 * worst}


def _spread(values: list[float]) -> dict[str, float]:
    """Smallest, median and largest of ``values``; ``{}`` where there are none."""
    if not values:
        return {}
    ordered = sorted(values)
    middle = len(ordered) // 2
    median = ordered[middle] if len(ordered) % 2 else (ordered[middle - 1] + ordered[middle]) / 2
    return {"min": ordered[0], "median": median, "max": ordered[-1]}


def _gripper(manifest: RunManifest | None) -> str:
    """The gripper the labels were made for, in words: the box model and its opening, or a
    robot description's preset or URDF with its digest, palm link and opening range."""
    if manifest is None:
        return ""
    gripper = manifest.config.annotation.gripper
    hand = gripper.hand
    if hand is None:
        return f"{gripper.name} (box model, opening {gripper.opening:g} m)"
    low, high = hand.opening_range or (float("nan"), float("nan"))
    return (
        f"{gripper.name} ({hand.label}, urdf sha256 {(hand.urdf_sha256 or '')[:12]}, palm "
        f"{hand.palm}, opening {low:g}-{high:g} m)"
    )


def _software(manifest: RunManifest | None) -> dict[str, str]:
    """Name to version of what made the store; ``{}`` where it was not recorded."""
    software = manifest.software if manifest is not None else None
    if software is None:
        return {}
    return {
        "python": software.python,
        "gpnet-datagen": f"{software.package} (source {software.package_sha256[:12]})",
    } | {name: version or "not installed" for name, version in software.dependencies.items()}


def task_keys(url: str | Path, **storage_options: Any) -> dict[str, Any]:
    """Keys (stored objects) and bytes per committed task of the store at ``url``: the keys
    under ``objects/<id>/``, ``scenes/<id>/`` and ``commits/<id>/`` count for task ``<id>``.
    ``{"object": {...}, "scene": {...}, "root_keys": n}``, each kind (where the store holds
    one) with its ``tasks``, ``keys_mean``, ``keys_min``, ``keys_max``, ``views``, ``bytes``
    and ``bytes_per_view``. Reads every key's bytes (their sizes), as the data digest does."""
    store = open_store(url, read_only=True, **storage_options)
    keys = list_prefix(store, "")
    sizes = [len(v or b"") for v in get_many(store, keys)]
    tasks: dict[str, list[int]] = {}
    other = 0
    for key, size in zip(keys, sizes, strict=True):
        parts = key.split("/")
        if len(parts) > 2 and parts[0] in (OBJECTS, SCENES, COMMITS):
            tasks.setdefault(parts[1], []).append(size)
        else:
            other += 1
    commits = {c.id: c for c in read_commits(store) if c.status == "ok"}
    out: dict[str, Any] = {"root_keys": other}
    for kind in ("object", "scene"):
        ids = sorted(t for t in tasks if t in commits and commits[t].kind == kind)
        if not ids:
            continue
        counts = [len(tasks[t]) for t in ids]
        stored = sum(sum(tasks[t]) for t in ids)
        views = sum(commits[t].views for t in ids)
        out[kind] = {
            "tasks": len(ids),
            "keys_mean": sum(counts) / len(ids),
            "keys_min": min(counts),
            "keys_max": max(counts),
            "views": views,
            "bytes": stored,
            "bytes_per_view": stored / max(views, 1),
        }
    return out
