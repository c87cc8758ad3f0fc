"""Records of one annotated object (SPEC §1-§5), validated on construction.

Frames: ``object`` is the prepared mesh (metres, origin at the centre of mass); ``world`` has
the table top at ``z = table.top_z``; ``grasp`` as SPEC §0.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator

from gpnet_datagen.schemas.arrays import check_array, check_rigid_transforms
from gpnet_datagen.schemas.cross_checks import cross_check

_RECORD = ConfigDict(extra="forbid", frozen=True, arbitrary_types_allowed=True)
GRASP_ARRAYS = ("contacts", "normals", "axes", "widths", "epsilon")
SETTLE_ARRAYS = ("probabilities", "moved", "turned", "kept")
HINGE_ARRAYS = (
    "free",
    "object_free",
    "region_medians_deg",
    "region_counts",
    "full_circle",
    "collision_free",
    "positive",
)


class StablePoseTable(BaseModel):
    """Stable resting poses, most probable first.

    transforms : (P, 4, 4) float64, T_world_object
    probabilities : (P,) float64 in [0, 1]
    """

    model_config = _RECORD
    transforms: Any
    probabilities: Any

    @field_validator("transforms")
    @classmethod
    def _transforms(cls, v: Any) -> np.ndarray:
        array = check_array(v, "stable_poses.transforms", (None, 4, 4), np.float64, finite=True)
        check_rigid_transforms(array, "stable_poses.transforms")
        return array

    @field_validator("probabilities")
    @classmethod
    def _probabilities(cls, v: Any) -> np.ndarray:
        return check_array(
            v, "stable_poses.probabilities", (None,), np.float64, finite=True, low=0, high=1
        )

    @cross_check
    def _lengths(self) -> StablePoseTable:
        if len(self.transforms) != len(self.probabilities):
            raise ValueError("stable_poses: transforms and probabilities differ in length")
        if len(self.transforms) == 0:
            raise ValueError("stable_poses: at least one pose is required")
        if np.any(np.diff(self.probabilities) > 1e-12):
            raise ValueError("stable_poses.probabilities: not most probable first")
        if self.probabilities.sum() > 1.0 + 1e-6:
            raise ValueError("stable_poses.probabilities: sum above 1")
        return self

    def __len__(self) -> int:
        return len(self.probabilities)


class SettleTable(BaseModel):
    """The settle of SPEC §2a of every quasi-static pose, most probable first; the kept ones,
    in order, are the object's ``stable_poses``.

    probabilities : (Q,) float64 in [0, 1], the quasi-static probability of each pose
    moved : (Q,) float64, the centre of mass's displacement in the settle, m (NaN: the settle
        was off)
    turned : (Q,) float64, the rotation in the settle, degrees (NaN: the settle was off)
    kept : (Q,) bool, the pose held (moved and turned within the bounds) and was kept
    """

    model_config = _RECORD
    probabilities: Any
    moved: Any
    turned: Any
    kept: Any

    @field_validator("probabilities", "moved", "turned")
    @classmethod
    def _floats(cls, v: Any, info: ValidationInfo) -> np.ndarray:
        name = f"settle.{info.field_name}"
        array = check_array(v, name, (None,), np.float64)
        if np.any(array[np.isfinite(array)] < 0) or np.any(np.isinf(array)):
            raise ValueError(f"{name}: values must be finite and >= 0, or NaN")
        return array

    @field_validator("kept")
    @classmethod
    def _kept(cls, v: Any) -> np.ndarray:
        return check_array(v, "settle.kept", (None,), np.bool_)

    @cross_check
    def _lengths(self) -> SettleTable:
        n = len(self.kept)
        for name in ("probabilities", "moved", "turned"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"settle.{name}: length differs from settle.kept ({n})")
        if np.isnan(self.probabilities).any():
            raise ValueError("settle.probabilities: not a number")
        if np.any(np.isnan(self.moved) != np.isnan(self.turned)):
            raise ValueError("settle: moved and turned must be both measured or both NaN")
        if np.any(np.isnan(self.moved) & ~self.kept):
            raise ValueError("settle.kept: a pose that was not settled cannot be dropped")
        return self

    def __len__(self) -> int:
        return len(self.kept)


class GraspTable(BaseModel):
    """Grasps in the object frame, one per sampled contact.

    contacts : (G, 2, 3) float64, the two jaw contacts, metres
    normals : (G, 2, 3) float64, outward unit surface normals at the contacts
    axes : (G, 3) float64, unit closing axis from contact 0 to contact 1
    widths : (G,) float64, distance between the contacts, metres, > 0
    epsilon : (G,) float64, robust force closure in [0, 1]
    """

    model_config = _RECORD
    contacts: Any
    normals: Any
    axes: Any
    widths: Any
    epsilon: Any

    @field_validator("contacts")
    @classmethod
    def _contacts(cls, v: Any) -> np.ndarray:
        return check_array(v, "grasps.contacts", (None, 2, 3), np.float64, finite=True)

    @field_validator("normals", "axes")
    @classmethod
    def _units(cls, v: Any, info: ValidationInfo) -> np.ndarray:
        shape = (None, 2, 3) if info.field_name == "normals" else (None, 3)
        name = f"grasps.{info.field_name}"
        array = check_array(v, name, shape, np.float64, finite=True)
        if not np.allclose(np.linalg.norm(array, axis=-1), 1.0, atol=1e-6):
            raise ValueError(f"{name}: not unit vectors")
        return array

    @field_validator("widths")
    @classmethod
    def _widths(cls, v: Any) -> np.ndarray:
        array = check_array(v, "grasps.widths", (None,), np.float64, finite=True)
        if np.any(array <= 0):
            raise ValueError("grasps.widths: must be > 0")
        return array

    @field_validator("epsilon")
    @classmethod
    def _epsilon(cls, v: Any) -> np.ndarray:
        return check_array(v, "grasps.epsilon", (None,), np.float64, finite=True, low=0, high=1)

    @cross_check
    def _consistent(self) -> GraspTable:
        n = len(self.contacts)
        for name in ("normals", "axes", "widths", "epsilon"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"grasps.{name}: length differs from grasps.contacts ({n})")
        span = self.contacts[:, 1] - self.contacts[:, 0]
        if not np.allclose(np.linalg.norm(span, axis=-1), self.widths, atol=1e-9):
            raise ValueError("grasps.widths: not the distance between the contacts")
        if n and not np.allclose(span / self.widths[:, None], self.axes, atol=1e-6):
            raise ValueError("grasps.axes: not the direction from contact 0 to contact 1")
        return self

    def __len__(self) -> int:
        return len(self.widths)

    @property
    def centres(self) -> np.ndarray:
        """(G, 3) float64 grasp centres (tool centre points), object frame."""
        return self.contacts.mean(axis=1)


class HingeTable(BaseModel):
    """Hinge collision results per stable pose and grasp (SPEC §5).

    free : (P, G, H) bool, orientation h (angle ``h * step``) meets neither object nor table
        along the approach; H = 360 / step (24 by default)
    object_free : (G, H) bool, orientation h meets not the object itself (its own
        self-collision flags, pose-free: what a scene combines with its own checks, SPEC §9)
    region_medians_deg : (P, G, R) float64, median angle of each collision-free region in
        [0, 360), degrees from the grasp's reference orientation; NaN pads unused slots;
        R = H // 2 (the most regions a circle of H steps can hold). A region covering the
        whole circle has no median: its slot holds NaN and ``full_circle`` is set.
    region_counts : (P, G) int16, regions per grasp
    full_circle : (P, G) bool, every orientation is free
    collision_free : (P, G) bool, at least one orientation is free
    positive : (P, G) bool, epsilon >= threshold and collision-free (q = 1)
    step_deg : hinge step in degrees
    """

    model_config = _RECORD
    free: Any
    object_free: Any
    region_medians_deg: Any
    region_counts: Any
    full_circle: Any
    collision_free: Any
    positive: Any
    step_deg: float = Field(gt=0)

    @field_validator("free", "object_free", "full_circle", "collision_free", "positive")
    @classmethod
    def _bools(cls, v: Any, info: ValidationInfo) -> np.ndarray:
        ndim = 3 if info.field_name == "free" else 2
        return check_array(v, f"hinge.{info.field_name}", (None,) * ndim, np.bool_)

    @field_validator("region_medians_deg")
    @classmethod
    def _medians(cls, v: Any) -> np.ndarray:
        array = check_array(v, "hinge.region_medians_deg", (None, None, None), np.float64, low=0)
        if np.any(array >= 360.0):
            raise ValueError("hinge.region_medians_deg: values must lie in [0, 360)")
        return array

    @field_validator("region_counts")
    @classmethod
    def _counts(cls, v: Any) -> np.ndarray:
        return check_array(v, "hinge.region_counts", (None, None), np.int16, low=0)

    @cross_check
    def _consistent(self) -> HingeTable:
        p, g, h = self.free.shape
        if round(360.0 / self.step_deg) != h:
            raise ValueError(f"hinge.free: {h} orientations do not match a {self.step_deg}° step")
        if self.object_free.shape != (g, h):
            raise ValueError("hinge.object_free: shape does not match hinge.free")
        if np.any(self.free & ~self.object_free[None]):
            raise ValueError("hinge.free: an orientation free in a pose meets the object itself")
        if self.region_medians_deg.shape != (p, g, h // 2):
            raise ValueError("hinge.region_medians_deg: shape does not match hinge.free")
        for name in ("region_counts", "full_circle", "collision_free", "positive"):
            if getattr(self, name).shape != (p, g):
                raise ValueError(f"hinge.{name}: shape does not match hinge.free")
        if not np.array_equal(self.collision_free, self.free.any(axis=-1)):
            raise ValueError("hinge.collision_free: disagrees with hinge.free")
        if not np.array_equal(self.full_circle, self.free.all(axis=-1)):
            raise ValueError("hinge.full_circle: disagrees with hinge.free")
        if np.any(self.positive & ~self.collision_free):
            raise ValueError("hinge.positive: a positive grasp must be collision-free")
        starts = (self.free & ~np.roll(self.free, 1, axis=-1)).sum(axis=-1)
        if not np.array_equal(np.where(self.full_circle, 1, starts), self.region_counts):
            raise ValueError("hinge.region_counts: disagrees with the runs of hinge.free")
        filled = np.isfinite(self.region_medians_deg).sum(axis=-1)
        expected = np.where(self.full_circle, 0, self.region_counts)
        if not np.array_equal(filled, expected):
            raise ValueError("hinge.region_medians_deg: filled slots disagree with region_counts")
        return self


class CollisionTable(BaseModel):
    """The object's exact convex pieces (SPEC §2a), shared by every simulation of it.

    vertices : (K, 3) float64, object frame, metres: the pieces' hull vertices, stacked
    offsets : (C + 1,) int64, piece c is vertices[offsets[c]:offsets[c + 1]]
    """

    model_config = _RECORD
    vertices: Any
    offsets: Any
    method: Literal["source_pieces", "hull", "coacd", "deferred"] = Field(
        description="deferred: no pieces yet (a run without scenes, whose mesh neither its "
        "source's pieces nor its hull stand in for); made from the mesh where needed."
    )
    outward_error: float = Field(ge=0, description="Largest distance outside the surface, m.")
    volume_ratio: float = Field(
        0.0, ge=0, description="The pieces' volume over the mesh's (0: a store made before 0.2)."
    )

    @field_validator("vertices")
    @classmethod
    def _vertices(cls, v: Any) -> np.ndarray:
        return check_array(v, "collision.vertices", (None, 3), np.float64, finite=True)

    @field_validator("offsets")
    @classmethod
    def _offsets(cls, v: Any) -> np.ndarray:
        return check_array(v, "collision.offsets", (None,), np.int64, low=0)

    @cross_check
    def _pieces(self) -> CollisionTable:
        o = self.offsets
        if self.method == "deferred":
            if len(o) != 1 or o[0] != 0 or len(self.vertices):
                raise ValueError("collision: deferred pieces hold no vertices")
            return self
        if len(o) < 2 or o[0] != 0 or o[-1] != len(self.vertices) or np.any(np.diff(o) < 4):
            raise ValueError("collision.offsets: pieces of at least 4 vertices covering all")
        return self

    def pieces(self) -> list[np.ndarray]:
        """(n_c, 3) vertices of each piece; ``ValueError`` where they are deferred."""
        if self.method == "deferred":
            raise ValueError(
                "the collision pieces were deferred (made only where a stage needs them): make "
                "them from the mesh (datagen.collision_pieces.exact_collision)"
            )
        return np.split(self.vertices, self.offsets[1:-1])

    @classmethod
    def from_pieces(
        cls,
        pieces: list[np.ndarray],
        method: str,
        outward_error: float,
        volume_ratio: float = 0.0,
    ) -> CollisionTable:
        sizes = [len(p) for p in pieces]
        return cls(
            vertices=np.concatenate(pieces).astype(np.float64) if pieces else np.zeros((0, 3)),
            offsets=np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
            method=method,
            outward_error=outward_error,
            volume_ratio=volume_ratio,
        )


class ObjectAnnotation(BaseModel):
    """Everything ``workers.annotate_object`` computes for one object.

    vertices : (V, 3) float64, prepared mesh in the object frame, metres
    faces : (F, 3) int64, triangles into ``vertices``, outward winding
    source_scale : (3,) float64, per-axis scale the source (a URDF) applied before preparation
    center_of_mass : (3,) float64, the centre of mass in the scaled source frame (before
        rescaling); object frame = (source frame - center_of_mass) * scale
    """

    model_config = _RECORD
    object_id: str
    source: str
    checksum: str = Field(pattern=r"^[0-9a-f]{64}$")
    seed: int
    config_digest: str = Field(pattern=r"^[0-9a-f]{64}$")
    scale: float = Field(gt=0)
    source_scale: Any
    center_of_mass: Any
    volume: float = Field(gt=0, description="Volume of the prepared mesh, m³.")
    width: float = Field(gt=0, description="Smallest oriented-bounding-box extent, m.")
    extent: float = Field(
        0.0, ge=0, description="Largest oriented-bounding-box extent, m (0: before 0.2)."
    )
    size_cap: float = Field(
        1.0,
        gt=0,
        le=1,
        description="Factor by which mesh.max_extent scaled the object down (1: not capped).",
    )
    source_pieces: int = Field(ge=1, description="Connected pieces fused into the body.")
    quality_threshold: float = Field(ge=0, le=1, description="δ: positive iff ε >= δ and free.")
    vertices: Any
    faces: Any
    stable_poses: StablePoseTable
    dropped_poses: int = Field(
        0, ge=0, description="Quasi-static poses dropped because they did not hold (SPEC §2a)."
    )
    settle: SettleTable | None = Field(
        None, description="Every quasi-static pose's settle (None: a store made before 0.2)."
    )
    collision: CollisionTable
    grasps: GraspTable
    hinge: HingeTable

    @field_validator("source_scale", "center_of_mass")
    @classmethod
    def _vec3(cls, v: Any, info: ValidationInfo) -> np.ndarray:
        return check_array(v, str(info.field_name), (3,), np.float64, finite=True)

    @field_validator("vertices")
    @classmethod
    def _vertices(cls, v: Any) -> np.ndarray:
        return check_array(v, "vertices", (None, 3), np.float64, finite=True)

    @field_validator("faces")
    @classmethod
    def _faces(cls, v: Any) -> np.ndarray:
        return check_array(v, "faces", (None, 3), np.int64, low=0)

    @cross_check
    def _consistent(self) -> ObjectAnnotation:
        if len(self.faces) == 0 or self.faces.max() >= len(self.vertices):
            raise ValueError("faces: empty or index past the vertices")
        p, g, _ = self.hinge.free.shape
        if p != len(self.stable_poses) or g != len(self.grasps):
            raise ValueError("hinge: shape does not match stable_poses x grasps")
        if self.settle is not None:
            kept = self.settle.kept
            if kept.sum() != len(self.stable_poses) or (~kept).sum() != self.dropped_poses:
                raise ValueError("settle.kept: disagrees with stable_poses and dropped_poses")
            if not np.array_equal(self.settle.probabilities[kept], self.stable_poses.probabilities):
                raise ValueError("settle.probabilities: the kept ones are not stable_poses'")
        good = self.grasps.epsilon >= self.quality_threshold
        if not np.array_equal(self.hinge.positive, self.hinge.collision_free & good[None]):
            raise ValueError("hinge.positive: is not collision_free & (epsilon >= threshold)")
        return self
