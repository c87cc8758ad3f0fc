"""Grasps on one object: antipodal sampling, robust force closure, the box gripper's hinge
orientations and their collision checks (SPEC §3-§5). May import schemas and workers.hands.
"""
