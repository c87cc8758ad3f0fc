"""A group's small arrays packed into one stored array: few keys per object and scene.

An object's annotation (about 22 arrays) and a scene group's small tables (its scenes' poses
and grasp flags, every view's camera and indices, the label offsets) would each be an array
of their own: two keys each (metadata and one chunk) and a group's metadata per folder, about
90 keys an object. Here they are the bytes of one plain zarr array, ``<group>/packed``: 1-D
uint8, one chunk (the store's codecs: blosc zstd, CRC32C), each member's little-endian C-order
bytes from an offset aligned to 8 bytes, zero-filled between. The group's ``zarr.json``
attributes hold the index, ``attributes["packed"]``: member name -> {"offset": bytes,
"dtype": numpy's dtype string ("<f8", "|b1"), "shape": [...]}; a member's bytes are
``packed[offset : offset + prod(shape) * itemsize]``. Plain zarr and numpy read every member::

    group = zarr.open_group(store, path="objects/001", mode="r")
    raw = group["packed"][...]
    entry = group.attrs["packed"]["mesh/vertices"]
    size = int(np.prod(entry["shape"])) * np.dtype(entry["dtype"]).itemsize
    vertices = raw[entry["offset"] : entry["offset"] + size].view(entry["dtype"])
    vertices = vertices.reshape(entry["shape"])
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.abc.store import Store
from zarr.core.buffer import default_buffer_prototype
from zarr.core.sync import sync
from zarr.storage import LocalStore

from gpnet_datagen.storage.chunks import whole_now
from gpnet_datagen.storage.layout import PACK_ATTRIBUTE, PACKED, group_attributes

ALIGN = 8  # every member starts at a multiple of this many bytes


def pack(arrays: dict[str, np.ndarray]) -> tuple[np.ndarray, dict[str, dict[str, Any]]]:
    """(bytes (B,) uint8, index) of ``arrays`` packed in their order (see the module)."""
    index: dict[str, dict[str, Any]] = {}
    parts: list[np.ndarray] = []
    at = 0
    for name, array in arrays.items():
        data = np.ascontiguousarray(array, dtype=np.dtype(array.dtype).newbyteorder("<"))
        pad = -at % ALIGN
        if pad:
            parts.append(np.zeros(pad, np.uint8))
            at += pad
        index[name] = {"offset": at, "dtype": data.dtype.str, "shape": list(data.shape)}
        raw = data.reshape(-1).view(np.uint8)
        parts.append(raw)
        at += raw.size
    blob = np.concatenate(parts) if parts else np.zeros(0, np.uint8)
    return blob, index


def unpack(blob: np.ndarray, index: dict[str, Any], where: str = "packed") -> dict[str, np.ndarray]:
    """Every member of a packed ``blob`` (B,) uint8 by its ``index``, each a fresh array in
    native byte order; ``ValueError`` naming ``where`` for an index that does not fit."""
    out = {}
    for name, entry in index.items():
        out[name] = member(blob, entry, f"{where}: {name}")
    return out


def member(blob: np.ndarray, entry: Any, where: str) -> np.ndarray:
    """One member of ``blob`` by its index ``entry``; ``ValueError`` where it does not fit."""
    try:
        dtype = np.dtype(entry["dtype"])
        shape = tuple(int(n) for n in entry["shape"])
        start = int(entry["offset"])
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{where}: a malformed packed index entry ({err})") from None
    size = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if start < 0 or start + size > blob.size or any(n < 0 for n in shape):
        raise ValueError(
            f"{where}: its packed bytes {start}:{start + size} lie outside the {blob.size} "
            "stored: the index or the bytes are corrupt"
        )
    data = blob[start : start + size].view(dtype).reshape(shape)
    return data.astype(dtype.newbyteorder("="), copy=True)


def packed_index(store: Store, path: str) -> dict[str, Any] | None:
    """The packed index of the group at ``path`` (its ``zarr.json`` attributes), None where
    the group is missing or packs nothing."""
    root = getattr(store, "root", None)
    if isinstance(store, LocalStore) and root:  # a local file: read without the event loop
        try:
            raw = Path(root, path, "zarr.json").read_bytes()
        except (FileNotFoundError, NotADirectoryError):
            return None
    else:
        value = sync(store.get(f"{path}/zarr.json", prototype=default_buffer_prototype()))
        if value is None:
            return None
        raw = value.to_bytes()
    try:
        index = group_attributes(raw).get(PACK_ATTRIBUTE)
    except ValueError:
        return None
    return index if isinstance(index, dict) else None


def packed_bytes(store: Store, path: str) -> np.ndarray:
    """The stored bytes (B,) uint8 of the group at ``path``'s packed array: from its files
    directly on a local store (CRC32C checked), else through zarr."""
    direct = whole_now(store, f"{path}/{PACKED}")
    if direct is not None:
        return direct
    return np.asarray(zarr.open_array(store, path=f"{path}/{PACKED}", mode="r")[...])


def packed_arrays(group: zarr.Group) -> dict[str, np.ndarray]:
    """Every packed member of ``group`` by name ({} where it packs nothing)."""
    path = group.path.strip("/")
    index = packed_index(group.store, path)
    if index is None:
        return {}
    return unpack(packed_bytes(group.store, path), index, f"{path}/{PACKED}")


def packed_member(store: Store, path: str) -> np.ndarray | None:
    """The packed member at the store path ``path`` (``<kind>/<id>/<member name>``, e.g.
    ``objects/001/mesh/vertices``), None where no group above it packs that name."""
    parts = path.strip("/").split("/")
    for cut in range(len(parts) - 1, 0, -1):
        group, name = "/".join(parts[:cut]), "/".join(parts[cut:])
        index = packed_index(store, group)
        if index is not None and name in index:
            where = f"{group}/{PACKED}: {name}"
            return member(packed_bytes(store, group), index[name], where)
    return None
