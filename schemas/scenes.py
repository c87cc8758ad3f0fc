"""Records of one composed scene (SPEC §9), validated on construction.

Frames: ``world`` as SPEC §0, the support's top at ``support_z``; each object's grasps stay in
its own object frame, placed by ``T_world_object``.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_serializer

from gpnet_datagen.schemas.arrays import check_array, check_rigid_transforms
from gpnet_datagen.schemas.cross_checks import cross_check
from gpnet_datagen.schemas.records import ObjectAnnotation

# m: the open table as a body (physics, the validate check of sunk meshes): a slab this thick
# under its top, its top drawn in closed form everywhere else
OPEN_TABLE_THICKNESS = 0.1
_RECORD = ConfigDict(extra="forbid", frozen=True, arbitrary_types_allowed=True)
# "left_region": what stores of earlier versions wrote for an object that left the region
SCENE_REMOVAL_REASONS = (
    "no_placement",
    "left_support",
    "below_support",
    "no_headroom",
    "left_region",
)


class RemovedObject(BaseModel):
    """An object drawn for the scene that is not in it, and why."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    object_id: str
    reason: Literal["no_placement", "left_support", "below_support", "no_headroom", "left_region"]


class SceneRecord(BaseModel):
    """One scene and its objects' grasps there: a lone object in a stable pose on the open
    table (the smallest scene), or a settled clutter scene on the table or a furniture unit.

    object_ids : (K,) the objects in scene order; the k-th (from 1) has instance k
    T_world_object : (K, 4, 4) float64 settled poses
    grasp_offsets : (K + 1,) int64, object k's grasps are rows offsets[k - 1]:offsets[k]
    free : (ΣG, H) bool, orientation h of the grasp is free of the object, the other objects
        and the support (SPEC §9)
    positive : (ΣG,) bool, q = ε >= δ and some orientation free
    """

    model_config = _RECORD
    scene_id: str
    seed: int = Field(ge=0)
    mode: Literal["single", "arranged", "piled", "packed", "pile"] = Field(
        description="single: one object in a stable pose on the open table (the paper's "
        "views); arranged or piled: a clutter scene (SPEC §9)."
    )
    requested: int = Field(ge=1, description="Objects drawn for the scene.")
    redraws: int = Field(ge=0, description="Draws rejected before this one.")
    hull_redraws: int = Field(
        0,
        ge=0,
        description="Of ``redraws``, the draws placed again because an object rested on a "
        "bridging face of its own hull (scenes.hull_redraws) rather than settled on its exact "
        "pieces (SPEC §11a); stored only where above 0.",
    )
    removed: tuple[RemovedObject, ...]
    support: Literal["table", "desk", "sideboard", "shelf", "cabinet"] = "table"
    support_z: float = Field(description="Height of the top the objects stand on, m.")
    support_headroom: float | None = Field(
        None, gt=0, description="From the top to the board above, m; None: open above."
    )
    support_params: dict[str, float] = Field(
        default_factory=dict, description="Every number drawn for a furniture unit."
    )
    support_boxes: Any = Field(
        None,
        validate_default=True,
        description="(U, 2, 3) float64 world min/max corners of the unit's boxes; none for "
        "the open table (drawn in closed form).",
    )
    region_center: tuple[float, float]
    region_size: tuple[float, float]
    step_deg: float = Field(gt=0)
    object_ids: tuple[str, ...] = Field(min_length=1)
    T_world_object: Any
    grasp_offsets: Any
    free: Any
    positive: Any
    bodies: tuple[Literal["hull", "held", "pieces"], ...] = Field(
        (),
        description="Per object, the body it settled as: its convex hull, proven by the contact "
        "certificate; 'held', its hull to rest, then held still as its exact triangle mesh "
        "while what lay on a bridging face of its hull settled onto its real surface; or its "
        "exact pieces (SPEC §11a); empty for a lone object in a stable pose and in stores made "
        "before the certificate.",
    )
    contact_errors: tuple[float, ...] = Field(
        (),
        description="Per object, the certificate's worst distance of a contact on its body "
        "from its real surface, m (SPEC §11a); empty where ``bodies`` is.",
    )

    @model_serializer(mode="wrap")
    def _dump(self, handler: Any) -> dict[str, Any]:
        """The fields, without the certificate's where there are none (a lone object's scene
        and a store made before the certificate keep the attributes they had), nor
        ``hull_redraws`` where it is 0."""
        out: dict[str, Any] = handler(self)
        for name in ("bodies", "contact_errors"):
            if name in out and not len(out[name]):
                del out[name]
        if out.get("hull_redraws") == 0:  # a store made before the rule reads the same
            del out["hull_redraws"]
        return out

    @field_validator("T_world_object")
    @classmethod
    def _poses(cls, v: Any) -> np.ndarray:
        array = check_array(v, "scene.T_world_object", (None, 4, 4), np.float64, finite=True)
        check_rigid_transforms(array, "scene.T_world_object")
        return array

    @field_validator("support_boxes")
    @classmethod
    def _boxes(cls, v: Any) -> np.ndarray:
        boxes = np.zeros((0, 2, 3)) if v is None else v
        array = check_array(boxes, "scene.support_boxes", (None, 2, 3), np.float64, finite=True)
        if np.any(array[:, 1] < array[:, 0]):
            raise ValueError("scene.support_boxes: a max corner below its min corner")
        return array

    @field_validator("grasp_offsets")
    @classmethod
    def _offsets(cls, v: Any) -> np.ndarray:
        return check_array(v, "scene.grasp_offsets", (None,), np.int64, low=0)

    @field_validator("free")
    @classmethod
    def _free(cls, v: Any) -> np.ndarray:
        return check_array(v, "scene.free", (None, None), np.bool_)

    @field_validator("positive")
    @classmethod
    def _positive(cls, v: Any) -> np.ndarray:
        return check_array(v, "scene.positive", (None,), np.bool_)

    @cross_check
    def _consistent(self) -> SceneRecord:
        k = len(self.object_ids)
        if self.T_world_object.shape[0] != k or len(self.grasp_offsets) != k + 1:
            raise ValueError("scene: poses or grasp offsets do not match its objects")
        o = self.grasp_offsets
        if o[0] != 0 or np.any(np.diff(o) < 0) or o[-1] != len(self.free):
            raise ValueError("scene.grasp_offsets: not the CSR offsets of scene.free")
        if len(self.positive) != len(self.free):
            raise ValueError("scene.positive: length differs from scene.free")
        if self.free.shape[1] != round(360.0 / self.step_deg):
            raise ValueError("scene.free: orientations do not match the hinge step")
        if np.any(self.positive & ~self.free.any(axis=1)):
            raise ValueError("scene.positive: a positive grasp must have a free orientation")
        if k + len(self.removed) > self.requested:
            raise ValueError("scene: more objects placed and removed than drawn")
        if len(self.contact_errors) != len(self.bodies) or len(self.bodies) not in (0, k):
            raise ValueError("scene.bodies, scene.contact_errors: not one per object")
        if any(not np.isfinite(e) or e < 0 for e in self.contact_errors):
            raise ValueError("scene.contact_errors: a distance that is not finite and >= 0")
        return self

    def object_rows(self, k: int) -> slice:
        """Rows of ``free`` and ``positive`` of the scene's k-th object (k from 1)."""
        return slice(int(self.grasp_offsets[k - 1]), int(self.grasp_offsets[k]))


def pose_scene_id(object_id: str, pose_index: int) -> str:
    """The id of the scene of object ``object_id`` alone in stable pose ``pose_index``."""
    return f"{object_id}.pose-{pose_index}"


def pack_free(free: np.ndarray) -> np.ndarray:
    """(n, H) bool to (n, ⌈H/8⌉) uint8, bit h of orientation h (little-endian bit order):
    24 orientations are a 24-bit mask."""
    return np.packbits(free, axis=-1, bitorder="little")


def unpack_free(packed: np.ndarray, steps: int) -> np.ndarray:
    """Inverse of :func:`pack_free`: (n, ⌈H/8⌉) uint8 to (n, H) bool."""
    return np.unpackbits(packed, axis=-1, count=steps, bitorder="little").astype(bool)


def pose_scene(record: ObjectAnnotation, pose_index: int, table_z: float) -> SceneRecord:
    """The scene of ``record`` alone in stable pose ``pose_index`` on the open table at
    ``table_z``: its grasps' flags are the hinge's in that pose (SPEC §5: free of the object
    and the table), its region the object's origin."""
    T_world_object = record.stable_poses.transforms[pose_index]
    hinge = record.hinge
    return SceneRecord(
        scene_id=pose_scene_id(record.object_id, pose_index),
        seed=record.seed,
        mode="single",
        requested=1,
        redraws=0,
        removed=(),
        support="table",
        support_z=table_z,
        region_center=(float(T_world_object[0, 3]), float(T_world_object[1, 3])),
        region_size=(0.0, 0.0),
        step_deg=hinge.step_deg,
        object_ids=(record.object_id,),
        T_world_object=T_world_object[None],
        grasp_offsets=np.array([0, len(record.grasps)], dtype=np.int64),
        free=hinge.free[pose_index],
        positive=hinge.positive[pose_index],
    )


def pose_scenes(record: ObjectAnnotation, table_z: float) -> list[SceneRecord]:
    """The object's scenes, one per stable pose, in pose order."""
    return [pose_scene(record, p, table_z) for p in range(len(record.stable_poses))]
