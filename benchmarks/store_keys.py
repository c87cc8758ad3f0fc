"""Keys (stored objects) and bytes a store holds per task: per object (its annotation, its
scenes and its commit) and per clutter scene (its scene group and its commit).

    python benchmarks/store_keys.py STORE [--json FILE]

Lists every key of the store (a local folder or any URL ``open_store`` takes) and counts them
by task: ``objects/<id>/...``, ``scenes/<id>/...`` and ``commits/<id>/...`` go to task
``<id>``. Prints the mean, smallest and largest keys per object and per clutter scene, and
the stored bytes per view.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path
from typing import Any

from gpnet_datagen.storage.layout import COMMITS, OBJECTS, SCENES, is_scene_id
from gpnet_datagen.storage.reader import read_commits
from gpnet_datagen.storage.store import get_many, list_prefix, open_store


def count_keys(url: str) -> dict[str, Any]:
    """Keys and bytes by task kind: {"object": {...}, "scene": {...}, "root_keys": n}."""
    store = open_store(url, read_only=True)
    keys = list_prefix(store, "")
    sizes = [len(v or b"") for v in get_many(store, keys)]
    tasks: dict[str, list[int]] = defaultdict(list)
    other = 0
    for key, size in zip(keys, sizes, strict=True):
        parts = key.split("/")
        if len(parts) > 2 and parts[0] in (OBJECTS, SCENES, COMMITS):
            tasks[parts[1]].append(size)
        else:
            other += 1
    views = {c.id: c.views for c in read_commits(store) if c.status == "ok"}
    out: dict[str, Any] = {"root_keys": other}
    for kind in ("object", "scene"):
        ids = sorted(t for t in tasks if (is_scene_id(t) == (kind == "scene")) and t in views)
        if not ids:
            continue
        counts = [len(tasks[t]) for t in ids]
        stored = sum(sum(tasks[t]) for t in ids)
        n_views = sum(views[t] for t in ids)
        out[kind] = {
            "tasks": len(ids),
            "keys_mean": sum(counts) / len(ids),
            "keys_min": min(counts),
            "keys_max": max(counts),
            "views": n_views,
            "bytes": stored,
            "bytes_per_view": stored / max(n_views, 1),
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("store")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    found = count_keys(args.store)
    for kind in ("object", "scene"):
        if kind in found:
            f = found[kind]
            print(
                f"{kind}: {f['tasks']} tasks, keys {f['keys_mean']:.1f} "
                f"(min {f['keys_min']}, max {f['keys_max']}), "
                f"{f['bytes_per_view'] / 1e3:.1f} kB per view"
            )
    if args.json is not None:
        args.json.write_text(json.dumps(found, indent=1) + "\n")


if __name__ == "__main__":
    main()
