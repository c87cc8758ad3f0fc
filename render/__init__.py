"""Views of annotated objects: cameras, depth and mask rendering, sparse label rows."""

from gpnet_datagen.render.views import render_views

__all__ = ["render_views"]
