"""Where each thing lives in a store, and how it is encoded.

A store holds object annotations and scenes. Every view belongs to exactly one scene: a lone
object in one of its stable poses on the open table is the smallest scene (the paper's
views), a clutter scene places several objects on the table or a furniture unit (SPEC §9,
§10). Each task writes one scene group: an object's task its annotation and a scene per
stable pose, a clutter scene's task its one scene; and commits them together, last.

zarr.json                          root group; attributes["gpnet_datagen"] = RunManifest
commits/<id>/zarr.json             group whose attributes["commit"] is the task's Commit
                                   (id: the object's or the clutter scene's), written last in
                                   one operation: the task's output is visible iff present
objects/<object>/                  an object's annotation: three keys. attributes["record"] =
                                   its scalars, attributes["packed"] = the index of
    packed (B,) u1                 its arrays, packed (storage.packed: each member's bytes
                                   at its index's offset, its dtype and shape there):
    mesh/vertices (V, 3) f8, mesh/faces (F, 3) i8     prepared mesh, object frame
    stable_poses/transforms (P, 4, 4) f8, stable_poses/probabilities (P,) f8
    collision/vertices (K, 3) f8, collision/offsets (C + 1,) i8   exact convex pieces (CSR)
    settle/probabilities, moved (m), turned (deg) (Q,) f8, settle/kept (Q,) bool
                               every quasi-static pose's settle (NaN: off); kept ones = poses
    grasps/contacts, normals (G, 2, 3) f8, axes (G, 3) f8, widths, epsilon (G,) f8
    hinge/free (P, G, H) bool, region_medians_deg (P, G, H/2) f8, region_counts (P, G) i2,
          full_circle, collision_free, positive (P, G) bool
scenes/<id>/                       a task's scene group, nine keys: S scenes (an object's:
                                   S = P, scene s its stable pose s; a clutter scene's: S = 1)
                                   and their views; attributes["scenes"] = each scene's scalar
                                   fields, in order, attributes["packed"] = the index of
    packed (B,) u1                 its small tables, packed:
        scene/objects (S + 1,) i8           scene s places rows objects[s]:objects[s + 1]
        scene/T_world_object (ΣK, 4, 4) f8  each placed object's pose (settled, or stable)
        grasps/offsets (ΣK + 1,) i8         placed object r's grasps: offsets[r]:offsets[r + 1]
        grasps/free (ΣG, ⌈H/8⌉) u1          free orientations, bit h = orientation h (little)
        grasps/positive (ΣG,) bool          q of each (placed object, grasp) in its scene
        support/offsets (S + 1,) i8, support/boxes (ΣU, 2, 3) f8   a furniture unit's boxes,
                                            world min/max (0 rows: the open table)
        views/intrinsics (N, 3, 3) f8, views/T_world_camera (N, 4, 4) f8
        views/scene_index (N,) i4           the view's scene in the group
        views/pose_index, views/view_index (N,) i4   stable pose (0 in a clutter scene), view
        views/depth_rule_dropped (N,) i4    contacts dropped: the pixel shows a surface behind
        labels/offsets (N + 1,) i8  rows of view n are offsets[n]:offsets[n + 1] (CSR)
    images (N, 2, H, W) u2     chunk = 1 view's channel (1, 1, H, W), a view's two end to
                               end in the group's one shard (one range read); channel
                               DEPTH_CHANNEL (0): metres / 1e-4 (0.1 mm steps; 0 = no return),
                               channel INSTANCE_CHANNEL (1): 0 = no object, k = the scene's
                               k-th object
    label_ints (R, 4) i4       columns INT_COLUMNS (object_index k: the scene's k-th object)
    label_floats (R, 12) f4    columns FLOAT_COLUMNS; both in chunks of ROW_CHUNK rows, one
                               shard per group
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable
from typing import Any, Literal

from zarr.codecs import BloscCodec, Crc32cCodec

COMMITS = "commits"
COMMIT_ATTRIBUTE = "commit"
LEASE = "lease"  # the driver's lease: a group whose attributes["lease"] names its holder
LEASE_KEY = f"{LEASE}/zarr.json"  # its one key: a group, so that a plain zarr walk knows it
OBJECTS = "objects"
SCENES = "scenes"
ROOT_KEY = "gpnet_datagen"
PACKED = "packed"  # a group's small arrays, packed into one (storage.packed)
PACK_ATTRIBUTE = "packed"  # the group attribute that indexes them
IMAGES = "images"  # a scene group's arrays of their own: its images and its rows
DEPTH_CHANNEL = 0  # images[n, 0]: view n's depth steps
INSTANCE_CHANNEL = 1  # images[n, 1]: view n's instance map
IMAGE_CHANNELS = 2  # a view's chunks in the images array: its depth steps, its instance map
IMAGES_SHARD = "c/0/0/0/0"  # the images array's one shard, under its folder
LABEL_INTS = "label_ints"
LABEL_FLOATS = "label_floats"
DEPTH_UNIT = 1e-4  # metres per stored depth step
DEPTH_MAX = 65535 * DEPTH_UNIT
ROW_CHUNK = 4096
INT_COLUMNS = ("u", "v", "grasp_id", "object_index")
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
_SCENE_ID = re.compile(r"^scene-[0-9]{6,}$")
_SAFE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")


BLOSC_CNAME: Literal["zstd"] = "zstd"  # level 1: fast, and far under the size budget
BLOSC_CLEVEL = 1


def compressors() -> list:
    """Blosc zstd (level 1) with byte shuffle, then a CRC32C so that a flipped byte fails
    loudly."""
    return [BloscCodec(cname=BLOSC_CNAME, clevel=BLOSC_CLEVEL, shuffle="shuffle"), Crc32cCodec()]


def check_object_id(object_id: str) -> str:
    """``object_id`` if it is safe as a single path segment and zarr node name, else
    ``ValueError``: letters, digits, '.', '_' and '-', at most 128, the first a letter or
    digit (so never '.', '..', a hidden file or zarr's reserved '__' prefix)."""
    if not _SAFE.match(object_id):
        raise ValueError(
            f"object id {object_id!r} is not a safe store name "
            "(letters, digits, '.', '_', '-'; at most 128)"
        )
    return object_id


def check_object_ids(ids: Iterable[str]) -> None:
    """``ValueError`` naming the first of a run's object ids that is not a safe store name
    (:func:`check_object_id`), has a clutter scene's form (the two kinds of task share the
    commits' names), or is another's but for case (one folder on a case-insensitive disk)."""
    seen: dict[str, str] = {}
    for object_id in ids:
        check_object_id(object_id)
        if is_scene_id(object_id):
            raise ValueError(f"object id {object_id!r} has the form of a clutter scene's id")
        key = object_id.lower()
        if key in seen:
            if seen[key] == object_id:
                raise ValueError(f"object id {object_id!r} is given twice")
            raise ValueError(
                f"object ids {seen[key]!r} and {object_id!r} differ only in case: one folder "
                "on a case-insensitive disk"
            )
        seen[key] = object_id


def commit_prefix(task_id: str) -> str:
    """The folder of a task's commit (a zarr group of its own, so that a plain zarr walk of
    the store recognises every key)."""
    return f"{COMMITS}/{check_object_id(task_id)}"


def commit_key(task_id: str) -> str:
    """The one key whose presence makes a task's output visible."""
    return f"{commit_prefix(task_id)}/zarr.json"


def is_commit_key(key: str) -> bool:
    """Whether ``key`` (from a listing of the store) names a commit."""
    parts = key.split("/")
    return len(parts) == 3 and parts[0] == COMMITS and parts[2] == "zarr.json"


def scene_path(group_id: str) -> str:
    """The scene group of a task: an object's scenes, or a clutter scene."""
    return f"{SCENES}/{check_object_id(group_id)}"


def scene_id(index: int) -> str:
    """The id of the run's clutter scene number ``index``."""
    return f"scene-{index:06d}"


def is_scene_id(name: str) -> bool:
    """Whether ``name`` has the form of a clutter scene's id, which no object may take: an
    object's and a scene's task share the commits' names."""
    return _SCENE_ID.match(name) is not None


def group_metadata(attributes: dict[str, Any]) -> bytes:
    """The bytes of a zarr v3 group's ``zarr.json`` holding ``attributes``: written by us in
    one operation where zarr would write it in several."""
    document = {"zarr_format": 3, "node_type": "group", "attributes": attributes}
    return json.dumps(document, sort_keys=True, separators=(",", ":")).encode()


def group_attributes(raw: bytes) -> dict[str, Any]:
    """The attributes of a group's ``zarr.json``; ``ValueError`` if it is not one."""
    document = json.loads(raw)
    if not isinstance(document, dict) or document.get("node_type") != "group":
        raise ValueError("not a zarr group's metadata")
    attributes = document.get("attributes", {})
    if not isinstance(attributes, dict):
        raise ValueError("group attributes are not a mapping")
    return attributes


def object_path(object_id: str) -> str:
    return f"{OBJECTS}/{check_object_id(object_id)}"
