"""gpnet-datagen: training data for GP-net, grasp proposals from one depth image.

The package is one import namespace, ``gpnet_datagen``, built from the repository's top-level
folders (``pyproject.toml`` maps them): ``schemas`` (pure data), ``workers`` (objects' and
scenes' geometry and physics), ``render`` (views and label rows), ``storage`` (the store, its
reader and loaders) and ``datagen`` (the command line, the Ray driver and its tasks). The names
below are the public API; the subpackages never import this module, so it may import any of
them.

``import gpnet_datagen`` imports neither Ray nor the geometry stack (trimesh, pybullet,
embree): each public name is imported from its module on first use. The driver lives in
``gpnet_datagen.datagen.driver`` and is what ``datagen run`` calls.
"""

from typing import TYPE_CHECKING, Any

from gpnet_datagen.storage.software import package_version

if TYPE_CHECKING:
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
    from gpnet_datagen.storage.checks.validate import Problem, validate_store
    from gpnet_datagen.storage.info import store_info
    from gpnet_datagen.storage.loaders.targets import dense_targets
    from gpnet_datagen.storage.loaders.torch_adapter import torch_loader, torch_views
    from gpnet_datagen.storage.loaders.transforms import jet, kinect_noise
    from gpnet_datagen.storage.reader import Dataset, ViewSample, open_dataset
    from gpnet_datagen.workers.annotate import annotate_object

# the module of each public name: the `datagen` command imports this package, and answers
# --help and argument errors before any name that needs the geometry stack is used
_EXPORTS = {
    "AnnotationConfig": "gpnet_datagen.schemas.config",
    "AuditConfig": "gpnet_datagen.schemas.audit",
    "CameraConfig": "gpnet_datagen.schemas.config",
    "ConfigError": "gpnet_datagen.schemas.errors",
    "DatagenError": "gpnet_datagen.schemas.errors",
    "Dataset": "gpnet_datagen.storage.reader",
    "ForceClosureConfig": "gpnet_datagen.schemas.config",
    "GripperConfig": "gpnet_datagen.schemas.config",
    "MeshConfig": "gpnet_datagen.schemas.config",
    "MeshError": "gpnet_datagen.schemas.errors",
    "MeshErrorReason": "gpnet_datagen.schemas.errors",
    "ObjectAnnotation": "gpnet_datagen.schemas.records",
    "Problem": "gpnet_datagen.storage.checks.validate",
    "RenderConfig": "gpnet_datagen.schemas.config",
    "RunConfig": "gpnet_datagen.schemas.config",
    "SamplingConfig": "gpnet_datagen.schemas.config",
    "StablePoseConfig": "gpnet_datagen.schemas.config",
    "TableConfig": "gpnet_datagen.schemas.config",
    "ViewRecord": "gpnet_datagen.schemas.views",
    "ViewSample": "gpnet_datagen.storage.reader",
    "annotate_object": "gpnet_datagen.workers.annotate",
    "dense_targets": "gpnet_datagen.storage.loaders.targets",
    "jet": "gpnet_datagen.storage.loaders.transforms",
    "kinect_noise": "gpnet_datagen.storage.loaders.transforms",
    "open_dataset": "gpnet_datagen.storage.reader",
    "render_views": "gpnet_datagen.render.views",
    "store_info": "gpnet_datagen.storage.info",
    "torch_loader": "gpnet_datagen.storage.loaders.torch_adapter",
    "torch_views": "gpnet_datagen.storage.loaders.torch_adapter",
    "validate_store": "gpnet_datagen.storage.checks.validate",
}

__version__ = package_version()

# the public names, as ruff and type checkers read them: tests/test_package.py holds this list,
# the TYPE_CHECKING imports and _EXPORTS to the same names and modules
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


# the subpackages, each an attribute once imported (as ``import gpnet_datagen`` made them)
_SUBPACKAGES = ("datagen", "render", "schemas", "storage", "workers")


def __getattr__(name: str) -> Any:
    """A public name or a subpackage, imported on first use (PEP 562)."""
    import importlib

    if name in _SUBPACKAGES:
        return importlib.import_module(f"gpnet_datagen.{name}")
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'gpnet_datagen' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})
