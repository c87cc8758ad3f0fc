"""Grippers from robot descriptions: the hand's kinematics and collision bodies from a URDF, its
sweep along an approach, and its pybullet body (SPEC §12). May import schemas and the workers'
shared modules (frames).
"""
