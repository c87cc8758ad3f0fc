"""Mesh sources as they travel to a worker: the catalogue's entries and a source's bytes."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

Transport = Literal["bytes", "url"]


class CatalogueEntry(BaseModel):
    """One source of a catalogue, as listed by the driver (nothing of it read yet).

    ``source`` is the name the user gave (kept in the store), ``location`` where it is read:
    a path on the driver's disk or a URL that every node can reach. ``transport`` says how a
    worker gets it: ``bytes`` (the driver reads it and the task carries the bytes through
    Ray's object store) or ``url`` (the worker reads ``location`` itself).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)
    source: str
    location: str
    transport: Transport


class SourceFile(BaseModel):
    """One file of a source: its bytes, or why a reader that looked for it found none."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    location: str = Field(description="Where it was read: a path or a URL.")
    data: bytes | None = None
    reason: Literal["", "missing_file", "unreadable"] = Field(
        "", description="Set when data is None: what the reader found."
    )
    message: str = ""


class SourceBundle(BaseModel):
    """Everything needed to read one object without touching any disk: the main file (a mesh
    or a URDF) and, for a URDF, the mesh it names. Files read by the one who made the bundle
    (the driver, or the worker for a ``url`` source)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    source: str = Field(description="The source as the user named it (kept in the store).")
    main: SourceFile
    mesh: SourceFile | None = Field(None, description="The mesh a URDF names, else None.")
    urdf_mesh_name: str = Field("", description="The mesh's file name as the URDF gives it.")

    def complete(self) -> bool:
        """Whether every file it names was read."""
        return self.main.data is not None and (self.mesh is None or self.mesh.data is not None)


class CatalogueInfo(BaseModel):
    """What the run manifest records of a catalogue: enough to tell another one apart."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    spec: str = Field(description="The --catalogue argument ('' for the embedded default).")
    entries: int = Field(ge=0)
    listing_sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
