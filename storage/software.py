"""The software that makes a store's bytes, as its manifest and commits record it."""

from __future__ import annotations

import functools
import hashlib
import platform
from importlib import metadata
from pathlib import Path

from gpnet_datagen.schemas.manifest import SoftwareVersions

# The distributions whose release can change an output byte: arrays (numpy), hulls and graphs
# (scipy), mesh processing (trimesh), the fused body (manifold3d), collision bodies (coacd),
# ray casts (embreex), collisions (python-fcl), physics (pybullet), the store's encoding
# (zarr, numcodecs) and image remapping (opencv).
BYTE_DEPENDENCIES = (
    "numpy",
    "scipy",
    "trimesh",
    "manifold3d",
    "coacd",
    "embreex",
    "python-fcl",
    "pybullet",
    "zarr",
    "numcodecs",
    "opencv-python-headless",
)

# The package's own modules: its root and the subpackages that pyproject.toml installs.
_PACKAGE_FOLDERS = ("", "datagen", "workers", "schemas", "render", "storage")


def package_version() -> str:
    """The installed gpnet-datagen version, ``0+unknown`` when run from a bare source tree."""
    try:
        return metadata.version("gpnet-datagen")
    except metadata.PackageNotFoundError:
        return "0+unknown"


@functools.cache
def software_versions() -> SoftwareVersions:
    """This process's :class:`SoftwareVersions` (read once per process)."""
    return SoftwareVersions(
        python=platform.python_version(),
        package=package_version(),
        package_sha256=source_digest(),
        dependencies={name: _installed(name) for name in BYTE_DEPENDENCIES},
    )


def source_digest() -> str:
    """SHA-256 over the package's Python sources: each file's path relative to the package
    and its bytes, in sorted order."""
    root = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    for folder in _PACKAGE_FOLDERS:
        for path in sorted((root / folder).glob("*.py")):
            digest.update(path.relative_to(root).as_posix().encode() + b"\0")
            digest.update(hashlib.sha256(path.read_bytes()).digest())
    return digest.hexdigest()


def _installed(name: str) -> str:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return ""
