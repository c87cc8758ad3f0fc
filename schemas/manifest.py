"""What a store says about itself: the run manifest and one commit record per object."""

from __future__ import annotations

import hashlib
import json
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_serializer

from gpnet_datagen.schemas.config import RunConfig
from gpnet_datagen.schemas.cross_checks import cross_check
from gpnet_datagen.schemas.sources import CatalogueInfo

# 2: commits and the lease are zarr groups (a plain zarr walk sees no stray key)
# 3: views store an instance map (uint16) instead of a mask, rows their object's index; scenes
# 4: one commit model; every view in a scene group (an object's: one scene per stable pose)
# 5: a group's small arrays packed into one array, its index in the group's attributes; a
#    scene group's image stacks and label rows at its top (few keys an object)
# 6: a scene group's two image stacks one array, images (N, 2, H, W) uint16: a view's depth
#    steps and instance map two chunks end to end (9 keys a scene group); the images' digest
#    the CRC32C of its stored chunks, not of its decoded bytes (a pass over a view's 27 kB,
#    not its 1.2 MB)
SCHEMA_VERSION = 6


class SoftwareVersions(BaseModel):
    """The software that made a store's bytes: Python, gpnet-datagen (its version and a digest
    of its own source files, which tells two checkouts of one version apart) and each
    dependency whose release can change an output byte."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    python: str = Field(description="The interpreter's version, e.g. 3.11.7.")
    package: str = Field(description="The installed gpnet-datagen version.")
    package_sha256: str = Field(
        pattern=r"^[0-9a-f]{64}$", description="SHA-256 of the package's own source files."
    )
    dependencies: dict[str, str] = Field(
        description="Distribution name to installed version ('' where it is not installed)."
    )

    def digest(self) -> str:
        """SHA-256 of the record in canonical JSON: what each commit stores."""
        text = json.dumps(self.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    def differences(self, other: SoftwareVersions) -> list[str]:
        """Each difference between ``self`` (a store's) and ``other`` (this machine's) that
        can change the bytes, as "name: this (store) vs that (here)". Python counts by its
        feature version (3.11), as its patch releases do not change numerics."""
        out = []
        if _feature(self.python) != _feature(other.python):
            out.append(f"Python: {self.python} (store) vs {other.python} (here)")
        if self.package != other.package:
            out.append(f"gpnet-datagen: {self.package} (store) vs {other.package} (here)")
        elif self.package_sha256 != other.package_sha256:
            out.append(
                f"gpnet-datagen's source: {self.package_sha256[:12]} (store) vs "
                f"{other.package_sha256[:12]} (here), both version {self.package}"
            )
        for name in sorted(set(self.dependencies) | set(other.dependencies)):
            old = self.dependencies.get(name, "") or "not installed"
            new = other.dependencies.get(name, "") or "not installed"
            if old != new:
                out.append(f"{name}: {old} (store) vs {new} (here)")
        return out


def _feature(version: str) -> str:
    return ".".join(version.split(".")[:2])


class RunManifest(BaseModel):
    """Root attributes of a store: the full validated config, its hash, seed and versions."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    schema_version: int = SCHEMA_VERSION
    package_version: str
    seed: int = Field(ge=0)
    config: RunConfig
    config_digest: str = Field(pattern=r"^[0-9a-f]{64}$")
    catalogue: CatalogueInfo | None = Field(
        None, description="The catalogue the run was made from (None: written outside a run)."
    )
    software: SoftwareVersions | None = Field(
        None, description="The software that made the store (None: a store made before 0.2)."
    )


class ArrayDigest(BaseModel):
    """Shape, dtype and a digest of one array, to find silent corruption: SHA-256 of the
    decoded bytes for the tables; for an image array the CRC32C of its stored chunks
    (``stored_crc32c``: of each view's two chunks as stored, depth then instance, each its
    blosc bytes without the CRC32C that ends it, view after view), which ties every chunk to
    its place without a second pass over the decoded images (each chunk's own CRC32C,
    checked when it is read, covers the bytes; this digest, that they are the ones the task
    wrote)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    shape: tuple[int, ...]
    dtype: str
    sha256: str | None = Field(None, pattern=r"^[0-9a-f]{64}$")
    stored_crc32c: str | None = Field(None, pattern=r"^[0-9a-f]{8}$")

    @cross_check
    def _one(self) -> ArrayDigest:
        if (self.sha256 is None) == (self.stored_crc32c is None):
            raise ValueError("an array digest holds exactly one of sha256 and stored_crc32c")
        return self

    @model_serializer(mode="wrap")
    def _without_the_other(self, handler: Any) -> dict[str, Any]:
        return {k: v for k, v in handler(self).items() if v is not None}


class Commit(BaseModel):
    """Written last, as one small file: a task's output is visible iff this exists.

    ``kind`` "object": an object's task, its annotation (``objects/<id>``) and its scenes,
    one per stable pose on the open table (``scenes/<id>``); "scene": a clutter scene's task,
    its one scene (``scenes/<id>``). ``status`` "ok": every array is complete; "failed": the
    mesh was rejected or the scene could not be composed, and ``reason``/``message`` say why
    (no arrays).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)
    id: str = Field(description="The object's id, or the clutter scene's.")
    kind: Literal["object", "scene"]
    status: Literal["ok", "failed"]
    reason: str = ""
    message: str = ""
    source: str = Field("", description="An object's source.")
    checksum: str = ""
    stable_poses: int = Field(0, ge=0)
    dropped_poses: int = Field(0, ge=0, description="Quasi-static poses that did not hold.")
    extent: float = Field(0.0, ge=0, description="An object's largest extent, m.")
    size_cap: float = Field(
        1.0, gt=0, le=1, description="Factor by which mesh.max_extent scaled it down."
    )
    grasps: int = Field(0, ge=0)
    scenes: int = Field(0, ge=0, description="Scenes in its scene group.")
    mode: str = Field("", description="single (an object's scenes), arranged or piled.")
    support: str = Field("table", description="The table, or the furniture unit's kind.")
    object_ids: tuple[str, ...] = Field((), description="The objects its scenes place.")
    requested: int = Field(0, ge=0)
    removed: int = Field(0, ge=0)
    views: int = Field(0, ge=0)
    label_rows: int = Field(0, ge=0)
    positive_rows: int = Field(0, ge=0)
    depth_rule_dropped: int = Field(
        0, ge=0, description="Contacts dropped because their pixel shows a surface behind them."
    )
    arrays: dict[str, ArrayDigest] = Field(
        {}, description="Every array's digest, by its path in the store."
    )
    record_sha256: str = Field("", description="SHA-256 of the annotation's scalar attributes.")
    scenes_sha256: str = Field("", description="SHA-256 of the scene group's attributes.")
    software_sha256: str = Field(
        "", description="SoftwareVersions.digest() of the process that wrote it."
    )
