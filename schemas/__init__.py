"""Pure data: configuration models, records and errors. Imports nothing of ours."""

from schemas.config import (
    AnnotationConfig,
    ForceClosureConfig,
    GripperConfig,
    MeshConfig,
    SamplingConfig,
    StablePoseConfig,
    TableConfig,
)
from schemas.errors import ConfigError, DatagenError, MeshError, MeshErrorReason
from schemas.records import GraspTable, HingeTable, ObjectAnnotation, StablePoseTable

__all__ = [
    "AnnotationConfig",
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
    "SamplingConfig",
    "StablePoseConfig",
    "StablePoseTable",
    "TableConfig",
]
