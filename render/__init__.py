"""Views of annotated objects and of scenes: cameras (robot-head ones before furniture units
included), depth and instance rendering, sparse label rows. Imports ``schemas`` and
``workers``."""

from gpnet_datagen.render.views import iter_views, render_views

__all__ = ["iter_views", "render_views"]
