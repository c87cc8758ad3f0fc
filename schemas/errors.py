"""The project's exceptions: one base class, subclasses that also inherit the matching builtin."""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from enum import StrEnum


class DatagenError(Exception):
    """Base of every error this project raises on purpose.

    ``object_id`` names the object concerned (empty when none is), so that a driver can record
    the failure against it and carry on.
    """

    def __init__(self, message: str, object_id: str = "") -> None:
        super().__init__(message)
        self.object_id = object_id
        self.message = message

    def __reduce__(self):  # keep object_id across pickling (Ray task boundaries)
        return (self.__class__, (self.message, self.object_id))


class MeshErrorReason(StrEnum):
    """Why a mesh was rejected (SPEC §1); stable strings, safe to store and group by."""

    UNREADABLE = "unreadable"
    UNSUPPORTED_FORMAT = "unsupported_format"
    MISSING_FILE = "missing_file"
    NO_FACES = "no_faces"
    NON_FINITE = "non_finite_vertices"
    TOO_MANY_FACES = "too_many_faces"
    NOT_WATERTIGHT = "not_watertight"
    NON_POSITIVE_VOLUME = "non_positive_volume"
    MULTIPLE_BODIES = "multiple_bodies"
    SCALE_OUT_OF_RANGE = "scale_out_of_range"
    NO_STABLE_POSE = "no_stable_pose"
    NO_POSE_HOLDS = "no_pose_holds"
    COLLISION_BODY_INEXACT = "collision_body_inexact"
    UNSAFE_PATH = "unsafe_path"  # a URDF's mesh outside the URDF's folder: never read


class MeshError(DatagenError, ValueError):
    """A mesh that cannot be used; ``reason`` says which SPEC §1 case it is."""

    def __init__(self, message: str, object_id: str = "", reason: str = "unreadable") -> None:
        super().__init__(message, object_id)
        self.reason = MeshErrorReason(reason)

    def __reduce__(self):
        return (self.__class__, (self.message, self.object_id, str(self.reason)))

    def __str__(self) -> str:
        prefix = f"{self.object_id}: " if self.object_id else ""
        return f"{prefix}[{self.reason}] {self.message}"


class ConfigError(DatagenError, ValueError):
    """A configuration that cannot be used; the message names the field."""


class SourceUnavailable(DatagenError, OSError):
    """A source that this process cannot read now (a network, a permission, a node that does
    not see the file): a task error, retried and reported, never a verdict on the mesh."""


class StoreUnreachable(DatagenError, ConnectionError):
    """An object store that answered an operation only with transient errors (503, 5xx,
    reset connections, timeouts) until its retry deadline passed: a task error, retried and
    reported, never committed as the object's failure (``--resume`` does the task later)."""


class SceneError(DatagenError, ValueError):
    """A scene that cannot be composed as its config asks (too few objects stay on the
    support after every redraw); ``reason`` is a stable string, stored with the scene."""

    def __init__(self, message: str, object_id: str = "", reason: str = "too_few_objects") -> None:
        super().__init__(message, object_id)
        self.reason = reason

    def __reduce__(self):
        return (self.__class__, (self.message, self.object_id, self.reason))


def behind(err: BaseException) -> Iterator[BaseException]:
    """``err``, then every error behind it, nearest first, each once: the exception a Ray task
    error carries (its ``cause``) and what each was raised from or during."""
    seen: set[int] = set()
    queue: deque[BaseException] = deque([err])
    while queue:
        current = queue.popleft()
        if id(current) in seen:
            continue
        seen.add(id(current))
        yield current
        for nearer in (getattr(current, "cause", None), current.__cause__, current.__context__):
            if isinstance(nearer, BaseException):
                queue.append(nearer)
