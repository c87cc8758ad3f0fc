"""Per-object geometry: mesh preparation, stable poses, grasps, force closure, hinge checks."""

from gpnet_datagen.workers.annotate import annotate_object

__all__ = ["annotate_object"]
