"""gpnet-datagen: training data for GP-net, grasp proposals from one depth image.

The package is one import namespace, ``gpnet_datagen``, built from the repository's top-level
folders (``pyproject.toml`` maps them): ``schemas`` (pure data), ``workers`` (objects' and
scenes' geometry and physics), ``render`` (views and label rows), ``storage`` (the store, its
reader and loaders) and ``datagen`` (the command line, the Ray driver and its tasks). The names
below are the public API; the subpackages never import this module, so it may import any of
them.

``import gpnet_datagen`` does not import Ray: the driver lives in
``gpnet_datagen.datagen.driver`` and is what ``datagen run`` calls.
"""

from gpnet_datagen.render.views import render_views
from gpnet_datagen.schemas.audit import AuditConfig
from gpnet_datagen.schemas.config import (
    AnnotationConfig,
    CameraConfig,
    ForceClosureConfig,
    GripperConfig,
    MeshConfig,
    RenderConfig,
    RunConfig,
    SamplingConfig,
    StablePoseConfig,
    TableConfig,
)
from gpnet_datagen.schemas.errors import ConfigError, DatagenError, MeshError, MeshErrorReason
from gpnet_datagen.schemas.records import ObjectAnnotation
from gpnet_datagen.schemas.views import ViewRecord
from gpnet_datagen.storage.info import store_info
from gpnet_datagen.storage.reader import Dataset, ViewSample, open_dataset
from gpnet_datagen.storage.software import package_version
from gpnet_datagen.storage.targets import dense_targets
from gpnet_datagen.storage.torch_adapter import torch_loader, torch_views
from gpnet_datagen.storage.transforms import jet, kinect_noise
from gpnet_datagen.storage.validate import Problem, validate_store
from gpnet_datagen.workers.annotate import annotate_object

__version__ = package_version()

__all__ = [
    "AnnotationConfig",
    "AuditConfig",
    "CameraConfig",
    "ConfigError",
    "Dataset",
    "DatagenError",
    "ForceClosureConfig",
    "GripperConfig",
    "MeshConfig",
    "MeshError",
    "MeshErrorReason",
    "ObjectAnnotation",
    "Problem",
    "RenderConfig",
    "RunConfig",
    "SamplingConfig",
    "StablePoseConfig",
    "TableConfig",
    "ViewRecord",
    "ViewSample",
    "__version__",
    "annotate_object",
    "dense_targets",
    "jet",
    "kinect_noise",
    "open_dataset",
    "render_views",
    "store_info",
    "torch_loader",
    "torch_views",
    "validate_store",
]
