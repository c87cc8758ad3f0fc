"""The scan-like stratum of ``datagen bench`` (SPEC §11): meshes like real scans — dense,
closed, concave, with small dimples — through the same stages as the default catalogue.

:func:`scan_meshes` writes them: pybullet_data's bunny and duck and the teddy's hull, a
dimpled sphere, and a mug-like cup, a thin plate and a wide bowl made of subdivided solids
(the cup and the bowl are what other objects nest in, in scenes), each about 16,000 faces,
with seeded surface noise (0.2 mm) and dimples (0.5-2.5 mm deep, as SPEC §11 measured on
real scans)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet_data
import trimesh

SCAN_FACES = 16_000


def scan_meshes(folder: Path, count: int, seed: int = 0) -> list[Path]:
    """The first ``count`` scan-like meshes as .obj files in ``folder``, seeded."""
    rng = np.random.default_rng(seed)
    data = Path(pybullet_data.getDataPath())
    makers = {
        "bunny": lambda: trimesh.load(data / "bunny.obj", force="mesh"),
        "cup": _cup,
        "duck": lambda: trimesh.load(data / "duck.obj", force="mesh"),
        "sphere": lambda: trimesh.creation.icosphere(subdivisions=3, radius=0.04),
        "plate": lambda: trimesh.creation.cylinder(radius=0.06, height=0.008, sections=96),
        "teddy": lambda: trimesh.load(data / "teddy2_VHACD_CHs.obj", force="mesh"),
        "bowl": _bowl,
    }
    out = []
    for name, make in list(makers.items())[:count]:
        mesh = _scan_like(make(), rng)
        path = folder / f"scan-{name}.obj"
        mesh.export(path)
        out.append(path)
    return out


def _vessel(radius: float, height: float, wall: float) -> trimesh.Trimesh:
    """An open cylinder of outer ``radius`` and ``height`` (m) with a ``wall``-thick side and
    bottom, standing on z = -height / 2."""
    outer = trimesh.creation.cylinder(radius=radius, height=height, sections=64)
    inner = trimesh.creation.cylinder(radius=radius - wall, height=height, sections=64)
    inner.apply_translation([0, 0, wall + 1e-4])
    return outer.difference(inner)


def _cup() -> trimesh.Trimesh:
    """A 4 cm radius, 10 cm tall cup with a 5 mm wall and bottom."""
    return _vessel(0.04, 0.10, 0.005)


def _bowl() -> trimesh.Trimesh:
    """A 6 cm radius, 4 cm tall bowl with a 6 mm wall and bottom."""
    return _vessel(0.06, 0.04, 0.006)


SCAN_COUNT = 7  # the meshes :func:`scan_meshes` makes at most


def _scan_like(mesh: trimesh.Trimesh, rng: np.random.Generator) -> trimesh.Trimesh:
    """``mesh`` merged, scaled to an 8 cm extent, subdivided to about :data:`SCAN_FACES`
    faces, its vertices moved along their normals by 0.2 mm noise and 12 dimples."""
    mesh = trimesh.Trimesh(mesh.vertices, mesh.faces)  # merged vertices, one body
    mesh.apply_scale(0.08 / float(max(mesh.extents)))
    while len(mesh.faces) * 4 <= SCAN_FACES * 1.5:
        mesh = mesh.subdivide()
    normals = mesh.vertex_normals
    offset = rng.normal(0.0, 2e-4, len(mesh.vertices))
    for centre in mesh.vertices[rng.choice(len(mesh.vertices), 12, replace=False)]:
        radius, depth = rng.uniform(0.004, 0.008), rng.uniform(5e-4, 2.5e-3)
        near = np.linalg.norm(mesh.vertices - centre, axis=1) / radius
        offset -= depth * np.clip(1.0 - near**2, 0.0, None)
    return trimesh.Trimesh(mesh.vertices + offset[:, None] * normals, mesh.faces)
