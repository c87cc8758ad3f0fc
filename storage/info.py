"""Summary figures of a store."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from gpnet_datagen.storage.reader import read_commits
from gpnet_datagen.storage.store import open_store, size_of


def store_info(url: str | Path, **storage_options: Any) -> dict[str, Any]:
    """Counts over the committed objects, with exactly the keys ``datagen info --json`` prints."""
    store = open_store(url, read_only=True, **storage_options)
    commits = read_commits(store)
    ok = [c for c in commits if c.status == "ok"]
    failed = [c for c in commits if c.status == "failed"]
    views = sum(c.views for c in ok)
    total = size_of(store)
    return {
        "objects_ok": len(ok),
        "objects_failed": len(failed),
        "failures": [{"object": c.object_id, "reason": c.reason} for c in failed],
        "stable_poses": sum(c.stable_poses for c in ok),
        "grasps": sum(c.grasps for c in ok),
        "views": views,
        "label_rows": sum(c.label_rows for c in ok),
        "positive_rows": sum(c.positive_rows for c in ok),
        "depth_rule_dropped": sum(c.depth_rule_dropped for c in ok),
        "bytes": total,
        "bytes_per_view": total / views if views else 0.0,
    }
