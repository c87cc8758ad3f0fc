"""A group's views encoded as they are rendered: compressed image chunks and label rows.

A worker keeps no view's images once it is encoded, only their stored bytes (about 27 kB a
view at the paper's numbers, against 1.8 MB of float depth and instance map), so its memory
does not grow with an object's views; the group is written, then committed, once every view
is in (nothing is visible before the commit).
"""

from __future__ import annotations

from collections.abc import Iterable

import google_crc32c
import numpy as np

from gpnet_datagen.schemas.views import LabelRows, ViewRecord
from gpnet_datagen.storage.chunks import encode_chunk, shard
from gpnet_datagen.storage.layout import (
    DEPTH_MAX,
    DEPTH_UNIT,
    FLOAT_COLUMNS,
    IMAGES,
    INT_COLUMNS,
    LABEL_FLOATS,
    LABEL_INTS,
)

IMAGE_ARRAYS = (IMAGES,)  # an array of its own, a chunk a view's steps and one its instance map
ROW_TABLES = (LABEL_INTS, LABEL_FLOATS)  # arrays of their own, chunks of rows


def encode_depth(depth: np.ndarray, most: float | None = None) -> np.ndarray:
    """Metres (..., H, W) float32 to 0.1 mm steps uint16; beyond 6.55 m becomes 0 (no return).

    ``most``: the largest depth, where the caller knows it (a view record's validation found
    it: :attr:`schemas.views.ViewRecord.depth_bounds`), which spares a pass over the steps:
    the largest step is its step, float32 rounding being monotonic."""
    steps = np.multiply(depth, _STEPS_PER_METRE, dtype=np.float32)
    if most is None:
        top = steps.max() if steps.size else -np.inf
    else:
        top = np.multiply(np.float32(most), _STEPS_PER_METRE, dtype=np.float32)
    if steps.size and top > DEPTH_MAX / DEPTH_UNIT:  # rare: mask only then
        steps[steps > DEPTH_MAX / DEPTH_UNIT] = 0.0
    steps += np.float32(0.5)
    return steps.astype(np.uint16)


_STEPS_PER_METRE = np.float32(1.0 / DEPTH_UNIT)


class EncodedViews:
    """The views of one scene group, in order, each encoded when :meth:`add` takes it.

    Holds per view: the stored bytes of its two images chunks (H, W) uint16 (its depth's
    0.1 mm steps, then its instance map: channels 0 and 1 of the images array), a running
    CRC32C of the image array's stored chunks (the commit's digest of the images:
    :class:`schemas.manifest.ArrayDigest`'s ``stored_crc32c``),
    its label rows (the record's read-only arrays, packed once for the whole group by
    :func:`pack_rows` when :meth:`arrays` is asked: two column stacks a group, not a view),
    and its small fields.
    """

    def __init__(self, group_id: str) -> None:
        self.group_id = group_id
        self.shape: tuple[int, int] | None = None
        self.chunks: dict[str, list[bytes]] = {name: [] for name in IMAGE_ARRAYS}
        self.crc32c = dict.fromkeys(IMAGE_ARRAYS, 0)
        self._labels: list[LabelRows] = []
        self._intrinsics: list[np.ndarray] = []
        self._poses: list[np.ndarray] = []
        self._index: list[tuple[int, int, int, int]] = []

    @classmethod
    def of(cls, group_id: str, views: Iterable[ViewRecord]) -> EncodedViews:
        out = cls(group_id)
        for view in views:
            out.add(view)
        return out

    def add(self, view: ViewRecord) -> None:
        """Encode ``view`` (of this group, the same image size as the others) and keep it."""
        if view.group_id != self.group_id:
            raise ValueError(f"views of another object or scene given with {self.group_id}")
        if self.shape is None:
            self.shape = view.depth.shape
        elif view.depth.shape != self.shape:
            raise ValueError(f"{self.group_id}: views of different image sizes")
        steps = encode_depth(view.depth, view.depth_bounds[1])
        # a chunk a channel, the view's two end to end in the images' shard: no stacking
        for image in (steps, view.instance):  # DEPTH_CHANNEL, then INSTANCE_CHANNEL
            chunk = encode_chunk(np.ascontiguousarray(image))
            self.chunks[IMAGES].append(chunk)
            # its blosc bytes, not its CRC32C: over both, a CRC32C is the same for any bytes
            self.crc32c[IMAGES] = google_crc32c.extend(self.crc32c[IMAGES], memoryview(chunk)[:-4])
        self._labels.append(view.labels)
        self._intrinsics.append(view.intrinsics)
        self._poses.append(view.T_world_camera)
        self._index.append(
            (view.scene_index, view.pose_index, view.view_index, view.depth_rule_dropped)
        )

    def __len__(self) -> int:
        return len(self._index)

    def scene_indices(self) -> np.ndarray:
        """(N,) int the scene of each view in its group."""
        return np.array([i[0] for i in self._index], dtype=np.int64)

    def counts(self) -> dict[str, int]:
        """What a commit counts of these views: views, label rows, positive rows (q = 1) and
        contacts the depth rule dropped."""
        return {
            "views": len(self),
            "label_rows": int(sum(len(rows) for rows in self._labels)),
            "positive_rows": int(sum(np.count_nonzero(rows.q) for rows in self._labels)),
            "depth_rule_dropped": int(sum(i[3] for i in self._index)),
        }

    def image_shape(self) -> tuple[int, int, int]:
        """(N, H, W): the views and their image size (the images array is (N, 2, H, W))."""
        h, w = self.shape or (0, 0)
        return len(self), h, w

    def image_shards(self) -> dict[str, bytes]:
        """The single shard of the image array (every view's chunk, in order)."""
        return {name: shard(chunks) for name, chunks in self.chunks.items()}

    def arrays(self) -> dict[str, np.ndarray]:
        """Every per-view and per-row array but the images."""
        n = len(self)
        counts = np.array([len(rows) for rows in self._labels], dtype=np.int64)
        ints, floats = pack_rows(self._labels)
        index = np.array(self._index, dtype=np.int32).reshape(n, 4)
        return {
            "views/intrinsics": _stack(self._intrinsics, (0, 3, 3)),
            "views/T_world_camera": _stack(self._poses, (0, 4, 4)),
            "views/scene_index": index[:, 0].copy(),
            "views/pose_index": index[:, 1].copy(),
            "views/view_index": index[:, 2].copy(),
            "views/depth_rule_dropped": index[:, 3].copy(),
            "labels/offsets": np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
            LABEL_INTS: ints,
            LABEL_FLOATS: floats,
        }


def pack_rows(labels: list[LabelRows]) -> tuple[np.ndarray, np.ndarray]:
    """The label rows of views, one view's after the other's, packed as (R, 4) int32 and
    (R, 12) float32 columns (:data:`storage.layout.INT_COLUMNS`, ``FLOAT_COLUMNS``)."""

    def column(name: str) -> np.ndarray:
        return np.concatenate([getattr(rows, name) for rows in labels])

    if not labels:
        ints = np.zeros((0, len(INT_COLUMNS)), np.int32)
        return ints, np.zeros((0, len(FLOAT_COLUMNS)), np.float32)
    uv = column("uv")
    ints = np.column_stack([uv[:, 0], uv[:, 1], column("grasp_id"), column("object_index")])
    floats = np.column_stack(
        [
            column("q"),
            column("epsilon"),
            column("collision_free"),
            column("quaternion"),
            column("width"),
            column("contact_depth"),
            column("tcp_uv"),
            column("tcp_depth"),
        ]
    )
    return (
        ints.astype(np.int32).reshape(-1, len(INT_COLUMNS)),
        floats.astype(np.float32).reshape(-1, len(FLOAT_COLUMNS)),
    )


def _stack(items: list[np.ndarray], empty: tuple[int, ...]) -> np.ndarray:
    return np.stack(items) if items else np.zeros(empty)
