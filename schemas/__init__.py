"""Pure data: the run configuration, the records of objects, views and scenes, the store's
manifest and commits, the audit's settings and results, and the project's errors. Imports
nothing of ours."""

from gpnet_datagen.schemas.config import (
    AnnotationConfig,
    CameraConfig,
    ForceClosureConfig,
    GripperConfig,
    MeshConfig,
    RenderConfig,
    SamplingConfig,
    StablePoseConfig,
    TableConfig,
)
from gpnet_datagen.schemas.errors import ConfigError, DatagenError, MeshError, MeshErrorReason
from gpnet_datagen.schemas.records import GraspTable, HingeTable, ObjectAnnotation, StablePoseTable

__all__ = [
    "AnnotationConfig",
    "CameraConfig",
    "ConfigError",
    "DatagenError",
    "ForceClosureConfig",
    "GraspTable",
    "GripperConfig",
    "HingeTable",
    "MeshConfig",
    "MeshError",
    "MeshErrorReason",
    "ObjectAnnotation",
    "RenderConfig",
    "SamplingConfig",
    "StablePoseConfig",
    "StablePoseTable",
    "TableConfig",
]
