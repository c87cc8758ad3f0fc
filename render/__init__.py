"""Views of annotated objects: cameras, depth and mask rendering, sparse label rows."""

from gpnet_datagen.render.views import iter_views, render_views

__all__ = ["iter_views", "render_views"]
