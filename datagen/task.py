"""The per-object task: prepare and annotate, render views, validate, write and commit."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from render import render_views
from schemas import MeshError
from schemas.config import RunConfig
from schemas.manifest import ObjectCommit
from storage.store import open_store
from storage.writer import write_failure, write_object
from workers import annotate_object

log = logging.getLogger(__name__)


def process_object(
    source: str | Path,
    object_id: str,
    config: RunConfig,
    seed: int,
    url: str,
    storage_options: dict[str, Any] | None = None,
) -> ObjectCommit:
    """Everything for one object, ending in its commit; a mesh error is committed as a
    failure with its reason, any other error propagates (so that the task is retried)."""
    store = open_store(url, **(storage_options or {}))
    try:
        record = annotate_object(source, config.annotation, seed, object_id=object_id)
    except MeshError as err:
        log.info("%s: rejected: %s", object_id, err)
        return write_failure(store, object_id, str(source), str(err.reason), err.message)
    log.info("%s: %d poses, %d grasps", object_id, len(record.stable_poses), len(record.grasps))
    views = render_views(record, config.cameras, config.render, seed, config.annotation.table.top_z)
    log.info("%s: %d views rendered", object_id, len(views))
    commit = write_object(store, record, views)
    log.info("%s: committed %d views, %d rows", object_id, commit.views, commit.label_rows)
    return commit
