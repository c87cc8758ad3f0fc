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


def pinned_versions(constraints: str) -> dict[str, str]:
    """Distribution name (lower case, ``-`` for ``_`` and ``.``) to the version that the
    text of a pip constraints file pins with ``==``."""
    pins = {}
    for line in constraints.splitlines():
        name, _, version = line.split("#")[0].strip().partition("==")
        if version:
            pins[_normal(name)] = version.strip()
    return pins


def moved_from(pins: dict[str, str]) -> dict[str, tuple[str, str]]:
    """Each installed distribution (gpnet-datagen and pip aside) whose version differs from
    ``pins``: name to (pinned, installed), the ones that can change the bytes first."""
    installed = {_normal(d.metadata["Name"]): d.version for d in metadata.distributions()}
    moved = {
        name: (pins.get(name, "not pinned"), version)
        for name, version in sorted(installed.items())
        if name not in {"gpnet-datagen", "pip"} and pins.get(name) != version
    }
    missing = {n: (pins[n], "not installed") for n in BYTE_DEPENDENCIES if n not in installed}
    first = {n: (moved | missing)[n] for n in BYTE_DEPENDENCIES if n in moved | missing}
    return first | moved


def _normal(name: str) -> str:
    return name.strip().lower().replace("_", "-").replace(".", "-")


def _installed(name: str) -> str:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return ""
