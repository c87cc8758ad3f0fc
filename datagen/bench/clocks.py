"""Thread-CPU clocks around the calls a focused benchmark wants to see inside a phase."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any


def clocked(
    function: Callable[..., Any],
    tally: dict[str, float],
    name: str,
    calls: dict[str, int] | None = None,
) -> Callable[..., Any]:
    """``function`` wrapped so that each call adds its thread-CPU seconds to ``tally[name]``
    (and one to ``calls[name]``, where given), the call's error or result passed on. A clock
    costs about a microsecond a call, inside what it measures."""

    def inner(*args: Any, **kwargs: Any) -> Any:
        start = time.thread_time()
        try:
            return function(*args, **kwargs)
        finally:
            tally[name] = tally.get(name, 0.0) + time.thread_time() - start
            if calls is not None:
                calls[name] = calls.get(name, 0) + 1

    return inner
