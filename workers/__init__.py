"""Per-object geometry: mesh preparation, stable poses, grasps, force closure, hinge checks."""

from workers.annotate import annotate_object

__all__ = ["annotate_object"]
