"""``RunConfig``: every section of a run together, and its digest."""

from __future__ import annotations

from pydantic import Field

from gpnet_datagen.schemas.config.annotation import AnnotationConfig
from gpnet_datagen.schemas.config.base import FrozenModel, canonical_digest
from gpnet_datagen.schemas.config.cameras import CameraConfig
from gpnet_datagen.schemas.config.furniture import FurnitureConfig
from gpnet_datagen.schemas.config.render import RenderConfig
from gpnet_datagen.schemas.config.scenes import SceneConfig
from gpnet_datagen.schemas.config.storage import StorageConfig


class RunConfig(FrozenModel):
    """Everything a run needs: per-object annotation, cameras and rendering (the dataset),
    and where its storage service is (not the dataset: excluded from the digest)."""

    annotation: AnnotationConfig = AnnotationConfig()
    cameras: CameraConfig = CameraConfig()
    render: RenderConfig = RenderConfig()
    scenes: SceneConfig = SceneConfig()
    furniture: FurnitureConfig = FurnitureConfig()
    storage: StorageConfig = Field(StorageConfig(), exclude=True)

    def digest(self) -> str:
        """SHA-256 of the canonical JSON of this config."""
        return canonical_digest(self)
