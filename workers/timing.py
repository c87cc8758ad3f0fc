"""Optional wall-clock accounting of a task's phases, for ``datagen bench``."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def timed(clock: dict[str, float] | None, name: str) -> Iterator[None]:
    """Add the seconds the block takes to ``clock[name]``; nothing when ``clock`` is None."""
    if clock is None:
        yield
        return
    start = time.perf_counter()
    try:
        yield
    finally:
        clock[name] = clock.get(name, 0.0) + time.perf_counter() - start
