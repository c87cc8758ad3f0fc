"""Where each thing lives in a store, and how it is encoded.

zarr.json                          root group; attributes["gpnet_datagen"] = RunManifest
commits/<object>.json              ObjectCommit, written last: the object is visible iff present
objects/<object>/                  group; attributes["record"] = the record's scalar fields
    mesh/vertices (V, 3) f8, mesh/faces (F, 3) i8     prepared mesh, object frame
    stable_poses/transforms (P, 4, 4) f8, stable_poses/probabilities (P,) f8
    grasps/contacts, normals (G, 2, 3) f8, axes (G, 3) f8, widths, epsilon (G,) f8
    hinge/free (P, G, H) bool, region_medians_deg (P, G, H/2) f8, region_counts (P, G) i2,
          full_circle, collision_free, positive (P, G) bool
    views/depth (N, H, W) u2   metres / 1e-4 (0.1 mm steps; 0 = no return), chunk = 1 view,
                               one shard per object
    views/mask (N, H, W) bool  chunk = 1 view, one shard per object
    views/intrinsics (N, 3, 3) f8, views/T_world_camera (N, 4, 4) f8,
    views/pose_index, views/view_index (N,) i4
    labels/offsets (N + 1,) i8  rows of view n are offsets[n]:offsets[n + 1] (CSR)
    labels/ints (R, 3) i4       columns INT_COLUMNS
    labels/floats (R, 12) f4    columns FLOAT_COLUMNS
"""

from __future__ import annotations

import re

from zarr.codecs import BloscCodec, Crc32cCodec

COMMITS = "commits"
OBJECTS = "objects"
ROOT_KEY = "gpnet_datagen"
DEPTH_UNIT = 1e-4  # metres per stored depth step
DEPTH_MAX = 65535 * DEPTH_UNIT
ROW_CHUNK = 4096
INT_COLUMNS = ("u", "v", "grasp_id")
FLOAT_COLUMNS = (
    "q",
    "epsilon",
    "collision_free",
    "qw",
    "qx",
    "qy",
    "qz",
    "width",
    "contact_depth",
    "tcp_u",
    "tcp_v",
    "tcp_depth",
)
_SAFE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")


def compressors() -> list:
    """Blosc zstd (level 1: fast, and far under the size budget) with byte shuffle, then a CRC32C
    so that a flipped byte fails loudly."""
    return [BloscCodec(cname="zstd", clevel=1, shuffle="shuffle"), Crc32cCodec()]


def check_object_id(object_id: str) -> str:
    """``object_id`` if it is safe as a single path segment, else ``ValueError``."""
    if not _SAFE.match(object_id):
        raise ValueError(
            f"object id {object_id!r} is not a safe store name "
            "(letters, digits, '.', '_', '-'; at most 128)"
        )
    return object_id


def commit_key(object_id: str) -> str:
    return f"{COMMITS}/{check_object_id(object_id)}.json"


def object_path(object_id: str) -> str:
    return f"{OBJECTS}/{check_object_id(object_id)}"
