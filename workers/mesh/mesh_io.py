"""Reading a mesh source: a mesh file, a URDF that points at one (from a path, a URL or bytes
read elsewhere), or an in-memory mesh."""

from __future__ import annotations

import hashlib
import io
import posixpath
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import fsspec
import numpy as np
import trimesh

from gpnet_datagen.schemas.errors import MeshError, SourceUnavailable
from gpnet_datagen.schemas.sources import SourceBundle, SourceFile

MESH_SUFFIXES = frozenset({".obj", ".stl", ".ply", ".off", ".glb", ".gltf"})
SUFFIXES = MESH_SUFFIXES | {".urdf"}


@dataclass(frozen=True)
class RawMesh:
    """A source as read, before any repair.

    vertices : (V, 3) float64, source frame, source units times ``source_scale``
    faces : (F, 3) int64
    """

    object_id: str
    source: str
    checksum: str
    source_scale: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray


def default_object_id(source: str | Path | trimesh.Trimesh | SourceBundle) -> str:
    """A readable id: the file's stem (``000`` for ``random_urdfs/000/000.urdf``)."""
    if isinstance(source, trimesh.Trimesh):
        return "mesh-" + _mesh_digest(source)[:12]
    if isinstance(source, SourceBundle):
        source = source.source
    return posixpath.splitext(posixpath.basename(str(source).rstrip("/")))[0]


def load_source(
    source: str | Path | trimesh.Trimesh | SourceBundle,
    object_id: str,
    **storage_options: Any,
) -> RawMesh:
    """Read ``source`` into a :class:`RawMesh`; raise :class:`MeshError` when its content
    cannot be used, :class:`SourceUnavailable` when it cannot be read here at all.

    ``source`` is an in-memory mesh, a :class:`SourceBundle` (bytes read elsewhere: no disk is
    touched), or a path or fsspec URL read in this process."""
    if isinstance(source, trimesh.Trimesh):
        return RawMesh(
            object_id,
            "<trimesh>",
            _mesh_digest(source),
            np.ones(3),
            np.asarray(source.vertices, dtype=np.float64),
            np.asarray(source.faces, dtype=np.int64),
        )
    if not isinstance(source, SourceBundle):
        source = read_bundle(str(source), str(source), **storage_options)
    return parse_bundle(source, object_id)


def read_bundle(location: str, source: str, **storage_options: Any) -> SourceBundle:
    """The files of the source at ``location`` (a path or fsspec URL): the file itself and, for
    a URDF, the mesh it names (relative to the URDF, in its folder or below: one elsewhere is
    never read, see :func:`outside_folder`). A file that is not there, or is a folder, is
    recorded as such; any other failure to read raises :class:`SourceUnavailable`."""
    suffix = _suffix(location)
    if suffix not in SUFFIXES:  # parse_bundle refuses it by its name: no need to read it
        return SourceBundle(source=source, main=SourceFile(location=location))
    fs, path = fsspec.core.url_to_fs(location, **storage_options)
    main = _read_file(fs, path, location)
    if suffix != ".urdf" or main.data is None:
        return SourceBundle(source=source, main=main)
    try:
        name, _ = urdf_mesh(main.data, "")
    except MeshError:  # parse_bundle reports it with the object's id
        return SourceBundle(source=source, main=main)
    if _suffix(name) not in MESH_SUFFIXES or outside_folder(name):  # refused by its name:
        return SourceBundle(source=source, main=main, urdf_mesh_name=name)  # never read
    mesh_path = posixpath.normpath(posixpath.join(posixpath.dirname(path), name))
    mesh = _read_file(fs, mesh_path, _mesh_location(location, path, mesh_path))
    return SourceBundle(source=source, main=main, mesh=mesh, urdf_mesh_name=name)


def parse_bundle(bundle: SourceBundle, object_id: str) -> RawMesh:
    """The mesh in ``bundle``; :class:`MeshError` with the reason its content gives."""
    suffix = _suffix(bundle.main.location)
    if suffix not in SUFFIXES:
        raise MeshError(
            f"unsupported file type {suffix or '(none)'!r}; use one of {sorted(SUFFIXES)}",
            object_id,
            "unsupported_format",
        )
    digest = hashlib.sha256()
    scale = np.ones(3)
    mesh_file, mesh_suffix = bundle.main, suffix
    if suffix == ".urdf":
        digest.update(_data(bundle.main, object_id))
        name, scale = urdf_mesh(_data(bundle.main, object_id), object_id)
        mesh_suffix = _suffix(name)
        if mesh_suffix not in MESH_SUFFIXES:
            raise MeshError(
                f"URDF mesh {posixpath.basename(name)} has unsupported type {mesh_suffix!r}",
                object_id,
                "unsupported_format",
            )
        if why := outside_folder(name):
            raise MeshError(
                f"the URDF's mesh {name!r} {why}: only a mesh in the URDF's folder or below "
                "it is read",
                object_id,
                "unsafe_path",
            )
        if bundle.mesh is None:
            raise MeshError(f"the URDF's mesh {name} was not read", object_id, "unreadable")
        mesh_file = bundle.mesh
        if mesh_file.data is None and mesh_file.reason == "missing_file":
            raise MeshError(
                f"URDF points at a missing mesh: {mesh_file.location}", object_id, "missing_file"
            )
    data = _data(mesh_file, object_id)
    digest.update(data)
    vertices, faces = _read_mesh(
        data, mesh_suffix, posixpath.basename(mesh_file.location), object_id
    )
    return RawMesh(object_id, bundle.source, digest.hexdigest(), scale, vertices * scale, faces)


def outside_folder(name: str) -> str:
    """Why the mesh file ``name`` that a catalogue's URDF gives lies outside the URDF's own
    folder and the folders below it ("is an absolute path", "is a URL", "leaves the URDF's
    folder" by ``..``), or "" where it lies inside: a catalogue from elsewhere never makes a
    worker or the driver read a file that it does not hold."""
    if name.startswith("/"):
        return "is an absolute path"
    if "://" in name:
        return "is a URL"
    if posixpath.normpath(name).split("/", 1)[0] == "..":
        return "leaves the URDF's folder"
    return ""


def _mesh_digest(mesh: trimesh.Trimesh) -> str:
    digest = hashlib.sha256(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    digest.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return digest.hexdigest()


def _suffix(location: str) -> str:
    return posixpath.splitext(location.rstrip("/"))[1].lower()


def _mesh_location(location: str, path: str, mesh_path: str) -> str:
    """``mesh_path`` (a filesystem path) written like ``location`` (a URL stays a URL)."""
    if "://" in location and not location.startswith("file://"):
        protocol = location.split("://", 1)[0]
        return f"{protocol}://{mesh_path}"
    return mesh_path


def _read_file(fs: Any, path: str, location: str) -> SourceFile:
    try:
        return SourceFile(location=location, data=fs.cat_file(path))
    except FileNotFoundError:
        return SourceFile(
            location=location, reason="missing_file", message=f"file not found: {location}"
        )
    except IsADirectoryError:
        return SourceFile(location=location, reason="unreadable", message=f"{location} is a folder")
    except Exception as err:  # fsspec backends raise their own types for a failed read
        raise SourceUnavailable(f"cannot read {location}: {type(err).__name__}: {err}") from err


def _data(file: SourceFile, object_id: str) -> bytes:
    if file.data is None:
        reason = file.reason or "unreadable"
        raise MeshError(file.message or f"{file.location} was not read", object_id, reason)
    return file.data


def urdf_mesh(text: bytes, object_id: str) -> tuple[str, np.ndarray]:
    """The first collision mesh a URDF names (else its first visual mesh), as written in it
    (relative to the URDF), and its scale (3,)."""
    try:
        root = ET.fromstring(text.decode())
    except (ET.ParseError, UnicodeDecodeError) as err:
        raise MeshError(f"URDF does not parse: {err}", object_id, "unreadable") from err
    meshes = root.findall(".//collision/geometry/mesh") or root.findall(".//visual/geometry/mesh")
    if not meshes or not meshes[0].get("filename"):
        raise MeshError("URDF names no mesh file", object_id, "unreadable")
    if len(meshes) > 1:
        raise MeshError(
            f"URDF lists {len(meshes)} meshes; only single-mesh URDFs are read (fuse the "
            "pieces into one mesh file, or pass the mesh itself)",
            object_id,
            "unsupported_format",
        )
    element = meshes[0]
    filename = element.get("filename", "").removeprefix("file://")
    if filename.startswith("package://"):
        raise MeshError(f"package:// paths are not resolved: {filename}", object_id, "unreadable")
    scale = np.ones(3)
    if element.get("scale"):
        try:
            values = np.array([float(s) for s in element.get("scale", "").split()])
        except ValueError as err:
            raise MeshError(f"URDF mesh scale does not parse: {err}", object_id) from err
        if values.size not in (1, 3) or not np.all(np.isfinite(values)) or np.any(values <= 0):
            raise MeshError(f"URDF mesh scale {values.tolist()} is not positive", object_id)
        scale = np.broadcast_to(values, (3,)).astype(np.float64)
    return filename, scale


def _read_mesh(
    data: bytes, suffix: str, name: str, object_id: str
) -> tuple[np.ndarray, np.ndarray]:
    """Positions and faces of every geometry in the file's bytes, textures and normals
    dropped."""
    try:
        loaded = trimesh.load(
            io.BytesIO(data),
            file_type=suffix.lstrip("."),
            force="mesh",
            process=False,
            skip_materials=True,
        )
    except Exception as err:  # trimesh raises many types for malformed files
        raise MeshError(
            f"cannot parse {name}: {type(err).__name__}: {err}", object_id, "unreadable"
        ) from err
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise MeshError(f"{name} holds no triangles", object_id, "no_faces")
    return (
        np.asarray(loaded.vertices, dtype=np.float64),
        np.asarray(loaded.faces, dtype=np.int64),
    )
