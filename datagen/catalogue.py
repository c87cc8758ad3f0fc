"""Mesh catalogues: the embedded default (pybullet_data's random_urdfs), a local path, folder or
glob, or any fsspec URL (``s3://bucket/prefix/``, a glob on a URL, ``memory://`` in tests).

Listing never reads a source. Each entry says how a worker gets it (``CatalogueEntry``): a
source on the driver's disk (or in its memory) travels as bytes with the task; a source at a
URL that every node can reach is read by the worker itself.
"""

from __future__ import annotations

import glob
import hashlib
import os
import posixpath
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any

from gpnet_datagen.schemas.sources import CatalogueEntry, CatalogueInfo
from gpnet_datagen.storage.layout import check_object_ids, is_scene_id
from gpnet_datagen.workers.mesh.mesh_io import SUFFIXES

DEFAULT_NAME = "pybullet_data/random_urdfs"  # how the embedded catalogue's sources are named
# fsspec protocols whose files live in this process or on this machine: shipped as bytes
_DRIVER_ONLY = ("memory", "file", "local")


@dataclass(frozen=True)
class Catalogue:
    """A listed catalogue: its entries (sorted), and the files of a folder that were skipped
    because they are neither meshes nor URDFs."""

    spec: str
    entries: list[CatalogueEntry]
    skipped: list[str] = field(default_factory=list)

    def info(self, entries: list[CatalogueEntry], ids: list[str]) -> CatalogueInfo:
        """What the manifest records of the ``entries`` a run uses (with their ``ids``)."""
        listing = "\n".join(f"{i}\t{e.source}" for i, e in zip(ids, entries, strict=True))
        return CatalogueInfo(
            spec=self.spec,
            entries=len(entries),
            listing_sha256=hashlib.sha256(listing.encode()).hexdigest(),
        )


def default_catalogue() -> Path:
    """Folder of the 1,000 convex-decomposition objects that ship with pybullet."""
    import pybullet_data

    return Path(pybullet_data.getDataPath()) / "random_urdfs"


def is_url(spec: str) -> bool:
    return re.match(r"^[A-Za-z][A-Za-z0-9+.-]*://", spec) is not None


def resolve_catalogue(spec: str | None, **storage_options: Any) -> Catalogue:
    """The sources named by ``spec``: a file, a folder (searched recursively: URDFs, and meshes
    that are not a URDF's own) or a glob, on the local disk or at an fsspec URL; ``None`` is
    the embedded default. ``FileNotFoundError`` when it names nothing, ``ValueError`` naming
    a source whose name is not UTF-8 (no manifest or summary could hold it)."""
    listed = _listed(spec, storage_options)
    for name in (spec or "", *(e.source for e in listed.entries)):
        if _escaped(name) != name:
            raise ValueError(f"a source's name is not UTF-8: {_escaped(name)}; rename it")
    return Catalogue(listed.spec, listed.entries, [_escaped(n) for n in listed.skipped])


def _escaped(name: str) -> str:
    """``name`` as printable text: the bytes of a name that is not UTF-8 escaped."""
    try:
        name.encode()
        return name
    except UnicodeEncodeError:
        return os.fsencode(name).decode(errors="backslashreplace")


def _listed(spec: str | None, storage_options: dict[str, Any]) -> Catalogue:
    if spec is None:
        root = default_catalogue()
        entries = [
            CatalogueEntry(
                source=f"{DEFAULT_NAME}/{p.relative_to(root).as_posix()}",
                location=str(p),
                transport="bytes",
            )
            for p in sorted(root.glob("*/*.urdf"))
        ]
        return Catalogue("", entries)
    if is_url(spec) and not spec.startswith("file://"):
        return _remote(spec, storage_options)
    return _local(spec.removeprefix("file://"))


def _local(spec: str) -> Catalogue:
    path = Path(spec)

    def entry(p: Path, name: str) -> CatalogueEntry:
        return CatalogueEntry(source=name, location=str(p.absolute()), transport="bytes")

    if path.is_file():
        return Catalogue(spec, [entry(path, spec)])
    if path.is_dir():
        found = sorted(path.rglob("*"))
        names = [PurePosixPath(p.relative_to(path).as_posix()) for p in found]
        kept, skipped = _objects(
            names, {n for n, p in zip(names, found, strict=True) if not p.is_dir()}
        )
        _refuse_empty(spec, kept, skipped)
        base = spec.rstrip("/")
        by_name = dict(zip(names, found, strict=True))
        return Catalogue(
            spec, [entry(by_name[n], f"{base}/{n}") for n in kept], [f"{base}/{n}" for n in skipped]
        )
    matches = sorted(glob.glob(spec, recursive=True))
    if not matches:
        raise FileNotFoundError(f"catalogue {spec!r} matches no file")
    return Catalogue(spec, [entry(Path(m), m) for m in matches])


def _remote(spec: str, storage_options: dict[str, Any]) -> Catalogue:
    import fsspec

    protocol = spec.split("://", 1)[0]
    transport = "bytes" if protocol in _DRIVER_ONLY else "url"
    fs, path = fsspec.core.url_to_fs(spec, **storage_options)

    def entry(p: str) -> CatalogueEntry:
        url = f"{protocol}://{p.lstrip('/')}" if protocol != "memory" else f"memory://{p}"
        return CatalogueEntry(source=url, location=url, transport=transport)

    if glob.has_magic(path):
        matches = sorted(fs.glob(path))
        if not matches:
            raise FileNotFoundError(f"catalogue {spec!r} matches no file")
        return Catalogue(spec, [entry(m) for m in matches])
    if fs.isdir(path):
        root = path.rstrip("/")
        files = sorted(fs.find(root))  # a listing: no source is read
        names = [PurePosixPath(posixpath.relpath(f, root)) for f in files]
        kept, skipped = _objects(names, set(names))
        _refuse_empty(spec, kept, skipped)
        return Catalogue(
            spec,
            [entry(f"{root}/{n}") for n in kept],
            [entry(f"{root}/{n}").source for n in skipped],
        )
    if fs.isfile(path):
        return Catalogue(spec, [entry(path)])
    raise FileNotFoundError(f"catalogue {spec!r} matches no file")


def _refuse_empty(spec: str, kept: list, skipped: list) -> None:
    """``FileNotFoundError`` for a folder that holds no mesh or URDF (as for a glob that
    matches nothing): a run over it would make an empty store and say it succeeded."""
    if not kept:
        others = f" ({len(skipped)} other files)" if skipped else ""
        raise FileNotFoundError(f"catalogue {spec!r} holds no mesh or URDF{others}")


def _objects(
    names: list[PurePosixPath], files: set[PurePosixPath]
) -> tuple[list[PurePosixPath], list[PurePosixPath]]:
    """Of a folder's entries ``names`` (``files`` are those that are plain files): the
    objects (URDFs, and meshes that are not the mesh of a URDF of the same name beside them),
    and the skipped files (neither meshes nor URDFs)."""
    entries = [n for n in names if n.suffix.lower() in SUFFIXES]
    urdfs = {(n.parent, n.stem) for n in entries if n.suffix.lower() == ".urdf"}
    kept = [n for n in entries if n.suffix.lower() == ".urdf" or (n.parent, n.stem) not in urdfs]
    skipped = [n for n in names if n in files and n.suffix.lower() not in SUFFIXES]
    return kept, skipped


def object_ids(entries: list[CatalogueEntry] | list[str] | list[Path]) -> list[str]:
    """A unique id per source, safe as a store key (:func:`check_object_ids`): its file stem,
    prefixed by as many parent folder names as it takes to tell apart sources that share a
    stem, ignoring case (one folder on a case-insensitive disk). Every character but letters,
    digits, '.', '_' and '-' becomes '_', leading '.', '_' and '-' are dropped (so no id is
    '..' or hidden), at most 128 characters; sources whose whole paths are alike that way
    keep their stems with 8 hex digits of their names' SHA-256. The name itself is kept in
    the store (each commit's ``source``). A stem of the form of a clutter scene's id
    (``scene-000000``), whose tasks share the commits' names with the objects', gets
    ``-object`` added."""

    def safe(parts: tuple[str, ...]) -> str:
        text = "-".join(parts)
        name = re.sub(r"[^A-Za-z0-9._-]", "_", text).lstrip("._-")[:128] or "object"
        return f"{name[:121]}-object" if is_scene_id(name) else name

    names = [e.source if isinstance(e, CatalogueEntry) else str(e) for e in entries]
    paths = [PurePosixPath(n.split("://", 1)[1] if is_url(n) else n) for n in names]
    if len(set(names)) < len(names):
        raise ValueError("the catalogue lists a source more than once")

    def at(k: int, depth: int) -> str:
        parents = paths[k].parent.parts
        return safe((*parents[len(parents) - depth :], paths[k].stem))

    def tagged(k: int) -> str:
        return f"{at(k, 0)[:119]}-{hashlib.sha256(names[k].encode()).hexdigest()[:8]}"

    # sources whose whole paths clean up alike (ignoring case): no parent folder tells them
    # apart, so each keeps its stem with 8 hex digits of its name's SHA-256
    whole = [at(k, len(p.parent.parts)).lower() for k, p in enumerate(paths)]
    alike = Counter(whole)
    hashed = {k for k in range(len(paths)) if alike[whole[k]] > 1}
    depth = dict.fromkeys(range(len(paths)), 0)
    while True:
        ids = {k: tagged(k) if k in hashed else at(k, depth[k]) for k in range(len(paths))}
        seen: dict[str, list[int]] = {}
        for k, i in ids.items():
            seen.setdefault(i.lower(), []).append(k)
        grown = False
        for group in (g for g in seen.values() if len(g) > 1):
            for k in group:
                if k not in hashed and depth[k] < len(paths[k].parent.parts):
                    depth[k] += 1
                    grown = True
        if not grown:
            break
    out = [ids[k] for k in range(len(paths))]
    check_object_ids(out)  # a hashed id that meets another source's own: refused, named
    return out
