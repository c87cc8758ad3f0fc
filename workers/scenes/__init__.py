"""Scenes: supports and furniture units, placing and settling several annotated objects, and their
grasps' scene collision flags (SPEC §9-§11a). May import schemas and the other workers sub-
packages.
"""
