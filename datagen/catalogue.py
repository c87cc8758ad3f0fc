"""Mesh catalogues: the embedded default (pybullet_data's random_urdfs) or a path or glob."""

from __future__ import annotations

import glob
from pathlib import Path

from workers.mesh_io import SUFFIXES


def default_catalogue() -> Path:
    """Folder of the 1,000 convex-decomposition objects that ship with pybullet."""
    import pybullet_data

    return Path(pybullet_data.getDataPath()) / "random_urdfs"


def resolve_catalogue(spec: str | None) -> list[Path]:
    """Sorted mesh sources named by ``spec``: a file, a folder (searched recursively for
    URDFs, else meshes) or a glob; ``None`` is the embedded default."""
    if spec is None:
        return sorted(default_catalogue().glob("*/*.urdf"))
    path = Path(spec)
    if path.is_file():
        return [path]
    if path.is_dir():
        urdfs = sorted(path.rglob("*.urdf"))
        return urdfs or sorted(p for p in path.rglob("*") if p.suffix.lower() in SUFFIXES)
    matches = sorted(Path(p) for p in glob.glob(spec, recursive=True))
    if not matches:
        raise FileNotFoundError(f"catalogue {spec!r} matches no file")
    return matches
