"""Run configuration: every number of the pipeline, with the SPEC's value as its default.

One module per section of :class:`RunConfig` (``annotation``, ``cameras``, ``render``,
``scenes``, ``furniture``, ``storage``), ``run`` for ``RunConfig`` itself; every model is
frozen and rejects unknown keys. Import the models from here.
"""

from gpnet_datagen.schemas.config.annotation import (
    AnnotationConfig,
    CollisionConfig,
    ForceClosureConfig,
    MeshConfig,
    SamplingConfig,
    StablePoseConfig,
    TableConfig,
)
from gpnet_datagen.schemas.config.cameras import CameraConfig
from gpnet_datagen.schemas.config.furniture import FurnitureConfig
from gpnet_datagen.schemas.config.gripper import GripperConfig, HandConfig, ToolFrameConfig
from gpnet_datagen.schemas.config.render import RenderConfig
from gpnet_datagen.schemas.config.run import RunConfig
from gpnet_datagen.schemas.config.scenes import SceneConfig
from gpnet_datagen.schemas.config.storage import RetryConfig, StorageConfig

__all__ = [
    "AnnotationConfig",
    "CameraConfig",
    "CollisionConfig",
    "ForceClosureConfig",
    "FurnitureConfig",
    "GripperConfig",
    "HandConfig",
    "MeshConfig",
    "RenderConfig",
    "RetryConfig",
    "RunConfig",
    "SamplingConfig",
    "SceneConfig",
    "StablePoseConfig",
    "StorageConfig",
    "TableConfig",
    "ToolFrameConfig",
]
