"""One digest of a store's data: what two stores of the same dataset share byte for byte."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from gpnet_datagen.storage.collision_cache import CACHE
from gpnet_datagen.storage.layout import (
    COMMIT_ATTRIBUTE,
    LEASE,
    ROOT_KEY,
    is_commit_key,
)
from gpnet_datagen.storage.store import get_many, list_prefix, open_store


def data_digest(url: str | Path, **storage_options: Any) -> str:
    """SHA-256 over every key of the store at ``url`` and its bytes, but the record of the
    software that made it (the manifest's ``software``, each commit's ``software_sha256``),
    the lease of a run in progress and the collision cache (bodies made from the stored
    meshes, keyed by their content: an audit may add some). The keys are read concurrently
    (on an object store) and hashed in their sorted order.

    Two runs of one catalogue, config and seed give the same digest wherever their software
    makes the same bytes, whatever else differs in the versions they record."""
    store = open_store(url, read_only=True, **storage_options)
    digest = hashlib.sha256()
    keys = [k for k in list_prefix(store, "") if k.split("/", 1)[0] not in (LEASE, CACHE)]
    for key, value in zip(keys, get_many(store, keys), strict=True):
        data = value or b""
        if key == "zarr.json":
            data = _without(data, ROOT_KEY, "software")
        elif is_commit_key(key):
            data = _without(data, COMMIT_ATTRIBUTE, "software_sha256")
        digest.update(key.encode() + b"\0" + hashlib.sha256(data).digest())
    return digest.hexdigest()


def _without(document: bytes, attribute: str, field: str) -> bytes:
    """A group's ``zarr.json`` with ``attributes[attribute][field]`` removed, as canonical
    JSON; a document that does not parse (a damaged key, which ``validate`` reports) as it
    is."""
    try:
        parsed = json.loads(document)
    except ValueError:
        return document
    attributes = parsed.get("attributes") if isinstance(parsed, dict) else None
    if isinstance(attributes, dict) and isinstance(attributes.get(attribute), dict):
        attributes[attribute].pop(field, None)
    return json.dumps(parsed, sort_keys=True, separators=(",", ":")).encode()
