"""Geometry and physics: an object's annotation (mesh preparation, stable poses and their
settle, collision bodies, grasps, force closure, hinge checks), composed and settled scenes,
furniture units and lift tests. Imports only ``schemas``."""

from gpnet_datagen.workers.annotate import annotate_object

__all__ = ["annotate_object"]
