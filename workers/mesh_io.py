"""Reading a mesh source: a mesh file, a URDF that points at one, or an in-memory mesh."""

from __future__ import annotations

import hashlib
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from gpnet_datagen.schemas.errors import MeshError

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


def default_object_id(source: str | Path | trimesh.Trimesh) -> str:
    """A readable id: the file's stem (``000`` for ``random_urdfs/000/000.urdf``)."""
    if isinstance(source, trimesh.Trimesh):
        return "mesh-" + _mesh_digest(source)[:12]
    return Path(source).stem


def load_source(source: str | Path | trimesh.Trimesh, object_id: str) -> RawMesh:
    """Read ``source`` into a :class:`RawMesh`; raise :class:`MeshError` when it cannot be read."""
    if isinstance(source, trimesh.Trimesh):
        return RawMesh(
            object_id,
            "<trimesh>",
            _mesh_digest(source),
            np.ones(3),
            np.asarray(source.vertices, dtype=np.float64),
            np.asarray(source.faces, dtype=np.int64),
        )
    path = Path(source)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise MeshError(
            f"unsupported file type {suffix or '(none)'!r}; use one of {sorted(SUFFIXES)}",
            object_id,
            "unsupported_format",
        )
    digest = hashlib.sha256()
    scale = np.ones(3)
    mesh_path = path
    if suffix == ".urdf":
        digest.update(_read_bytes(path, object_id))
        mesh_path, scale = _urdf_mesh(path, object_id)
        if mesh_path.suffix.lower() not in MESH_SUFFIXES:
            raise MeshError(
                f"URDF mesh {mesh_path.name} has unsupported type {mesh_path.suffix!r}",
                object_id,
                "unsupported_format",
            )
    digest.update(_read_bytes(mesh_path, object_id))
    vertices, faces = _read_mesh(mesh_path, object_id)
    return RawMesh(object_id, str(path), digest.hexdigest(), scale, vertices * scale, faces)


def _mesh_digest(mesh: trimesh.Trimesh) -> str:
    digest = hashlib.sha256(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    digest.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return digest.hexdigest()


def _read_bytes(path: Path, object_id: str) -> bytes:
    if not path.exists():
        raise MeshError(f"file not found: {path}", object_id, "missing_file")
    try:
        return path.read_bytes()
    except OSError as err:
        raise MeshError(f"cannot read {path}: {err.strerror}", object_id, "unreadable") from err


def _urdf_mesh(path: Path, object_id: str) -> tuple[Path, np.ndarray]:
    """The first collision mesh of a URDF (else its first visual mesh) and its scale."""
    try:
        root = ET.fromstring(path.read_text())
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
    mesh_path = (path.parent / filename).resolve()
    if not mesh_path.exists():
        raise MeshError(f"URDF points at a missing mesh: {mesh_path}", object_id, "missing_file")
    return mesh_path, scale


def _read_mesh(path: Path, object_id: str) -> tuple[np.ndarray, np.ndarray]:
    """Positions and faces of every geometry in the file, textures and normals dropped."""
    try:
        loaded = trimesh.load(path, force="mesh", process=False, skip_materials=True)
    except Exception as err:  # trimesh raises many types for malformed files
        raise MeshError(
            f"cannot parse {path.name}: {type(err).__name__}: {err}", object_id, "unreadable"
        ) from err
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise MeshError(f"{path.name} holds no triangles", object_id, "no_faces")
    return (
        np.asarray(loaded.vertices, dtype=np.float64),
        np.asarray(loaded.faces, dtype=np.int64),
    )
