"""Freed memory kept for the next view: glibc's allocator tuned for per-view arrays.

Reading a view makes about 9 MB of fresh arrays (the float depth, the mask, the dense target
maps), and the caller drops them before the next view. glibc gives such large blocks back to
the system as they are freed and maps them again, page by page, for the next view; every
page then faults in anew, which costs more than reading and decompressing the view. With
the thresholds set here, blocks up to ``mmap_bytes`` come from the heap and up to
``trim_bytes`` of freed heap is kept for reuse: the process may hold that much more memory
than it uses. :func:`opencv_threads` keeps OpenCV's functions to the task's own thread.
"""

from __future__ import annotations

import ctypes
import sys

_M_TRIM_THRESHOLD = -1  # glibc's mallopt parameters (malloc.h)
_M_MMAP_THRESHOLD = -3


def keep_freed_memory(mmap_bytes: int = 32 << 20, trim_bytes: int = 64 << 20) -> bool:
    """Set glibc's mmap and trim thresholds for this process (and the processes it forks
    after); False where the C library is not glibc's (macOS, musl), where nothing changes."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None)
        if not hasattr(libc, "gnu_get_libc_version"):
            return False
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    return bool(mallopt(_M_MMAP_THRESHOLD, mmap_bytes)) and bool(
        mallopt(_M_TRIM_THRESHOLD, trim_bytes)
    )


def opencv_threads(count: int = 1) -> int:
    """Run OpenCV's functions on ``count`` threads, the calling one included: one for a task
    on one CPU (a view's checks and its renderer's outline call them). Its own pool, one
    thread per core of the machine whatever the task was given, took another core's time
    beside each worker, and a thread's CPU clock missed the half of a check they did.
    Returns the count OpenCV had, to restore."""
    import cv2  # here: importing the allocator stays light

    before = cv2.getNumThreads()
    cv2.setNumThreads(count)
    return before
