"""Mesh catalogues: the embedded default (pybullet_data's random_urdfs) or a path or glob."""

from __future__ import annotations

import glob
from pathlib import Path

from gpnet_datagen.workers.mesh_io import SUFFIXES


def default_catalogue() -> Path:
    """Folder of the 1,000 convex-decomposition objects that ship with pybullet."""
    import pybullet_data

    return Path(pybullet_data.getDataPath()) / "random_urdfs"


def resolve_catalogue(spec: str | None) -> list[Path]:
    """Sorted mesh sources named by ``spec``: a file, a folder (searched recursively: URDFs,
    and meshes that are not a URDF's own) or a glob; ``None`` is the embedded default."""
    if spec is None:
        return sorted(default_catalogue().glob("*/*.urdf"))
    path = Path(spec)
    if path.is_file():
        return [path]
    if path.is_dir():
        entries = sorted(p for p in path.rglob("*") if p.suffix.lower() in SUFFIXES)
        urdfs = {(p.parent, p.stem) for p in entries if p.suffix.lower() == ".urdf"}
        # a mesh beside a URDF of the same name is that URDF's mesh, not an object of its own
        return [
            p for p in entries if p.suffix.lower() == ".urdf" or (p.parent, p.stem) not in urdfs
        ]
    matches = sorted(Path(p) for p in glob.glob(spec, recursive=True))
    if not matches:
        raise FileNotFoundError(f"catalogue {spec!r} matches no file")
    return matches


def object_ids(paths: list[Path]) -> list[str]:
    """A unique, store-safe id per source: its file stem, prefixed by as many parent folder
    names as it takes to tell apart sources that share a stem."""
    import re

    def safe(parts: tuple[str, ...]) -> str:
        text = "-".join(parts)
        return re.sub(r"[^A-Za-z0-9._-]", "_", text).lstrip("._-")[:128] or "object"

    if len(set(paths)) < len(paths):
        raise ValueError("the catalogue lists a source more than once")
    depth = {p: 0 for p in paths}
    while True:
        ids = {p: safe((*p.parent.parts[len(p.parent.parts) - depth[p] :], p.stem)) for p in paths}
        seen: dict[str, list[Path]] = {}
        for p, i in ids.items():
            seen.setdefault(i, []).append(p)
        clashes = [group for group in seen.values() if len(group) > 1]
        if not clashes:
            return [ids[p] for p in paths]
        grown = False
        for group in clashes:
            for p in group:
                if depth[p] < len(p.parent.parts):
                    depth[p] += 1
                    grown = True
        if not grown:  # names that clean up alike, or the same path twice: add a path hash
            import hashlib

            for group in clashes:
                if len(set(group)) < len(group):
                    raise ValueError(f"catalogue lists {group[0]} more than once")
                for p in group:
                    tag = hashlib.sha256(str(p).encode()).hexdigest()[:8]
                    ids[p] = f"{ids[p][:119]}-{tag}"
            return [ids[p] for p in paths]
