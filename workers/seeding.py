"""Per-object random generators derived from the run seed and the source's checksum."""

from __future__ import annotations

import hashlib

import numpy as np


def object_rng(seed: int, checksum: str, stage: str) -> np.random.Generator:
    """A generator for one stage of one object; independent of worker count and task order."""
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    stage_key = int.from_bytes(hashlib.sha256(stage.encode()).digest()[:8], "little")
    words = [int(checksum[i : i + 8], 16) for i in range(0, 64, 8)]
    return np.random.default_rng(np.random.SeedSequence([seed, stage_key, *words]))


def scene_checksum(scene_id: str) -> str:
    """The 64-hex key that stands for a scene where :func:`object_rng` takes a source's
    checksum: the scene's draws depend on the run seed and its id alone."""
    return hashlib.sha256(f"scene/{scene_id}".encode()).hexdigest()
