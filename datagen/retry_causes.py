"""Why a task's attempt ended without a result that the driver runs again: its node died,
its worker process died, its worker could not read its source, or the store did not answer
within its retry deadline."""

from __future__ import annotations

from gpnet_datagen.schemas.errors import SourceUnavailable, StoreUnreachable

NODE_DIED = "a node died"
WORKER_DIED = "a worker died"
SOURCE_UNREAD = "a worker could not read its source"
STORE_UNREACHABLE = "the store did not answer"
CAUSES = (NODE_DIED, WORKER_DIED, SOURCE_UNREAD, STORE_UNREACHABLE)


def retry_cause(err: Exception) -> str | None:
    """The cause, of :data:`CAUSES`, for which the task that raised ``err`` (what ``ray.get``
    raised) is run again; None for an error of the task itself, never retried.

    Ray fails a task with ``NodeDiedError`` when the node it ran on is gone (its raylet does
    not answer: killed, preempted, cut off) and ``WorkerCrashedError`` when only the worker
    process died (a SIGKILL, a segfault) or ``OutOfMemoryError`` when Ray's memory monitor
    killed it; the tasks are submitted with no retries of Ray's own, so that these are seen
    and counted."""
    from ray.exceptions import NodeDiedError, OutOfMemoryError, WorkerCrashedError

    if isinstance(err, NodeDiedError):
        return NODE_DIED
    if isinstance(err, WorkerCrashedError | OutOfMemoryError):
        return WORKER_DIED
    if isinstance(err, SourceUnavailable):  # Ray's error of the task is also its cause's type
        return SOURCE_UNREAD
    if isinstance(err, StoreUnreachable):  # past storage.retry's deadline, in the worker
        return STORE_UNREACHABLE
    return None
