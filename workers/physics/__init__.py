"""Physics in pybullet: worlds with explicit clients, the single-object settle of a stable pose
(SPEC §2a) and the lift simulator of the trials (SPEC §13). May import schemas, workers.grasps
and workers.hands.
"""
