"""What the loader gives of a store, view by view, as one digest: to show that two stores
(of two versions, or two layouts) hold the same data.

    python benchmarks/loader_fingerprint.py STORE [--json FILE]

For every view in the loader's order: its object ids, stable pose, view number and a SHA-256
over its depth, instance map, mask, intrinsics, camera pose, label rows and dense targets.
Prints the number of views and the SHA-256 of that list; ``--json`` writes the list too.
"""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

import numpy as np

from gpnet_datagen import open_dataset


def fingerprint(url: str) -> list[list]:
    """[index, object ids, pose index, view index, digest] of every view of ``url``."""
    ds = open_dataset(url)
    out = []
    for i in range(len(ds)):
        sample = ds[i]
        digest = hashlib.sha256()
        for image in (sample.depth, sample.instance, sample.mask):
            digest.update(np.ascontiguousarray(image).tobytes())
        digest.update(sample.intrinsics.tobytes() + sample.T_world_camera.tobytes())
        for maps in (sample.labels, ds.dense_targets(i)):
            for name in sorted(maps):
                digest.update(name.encode() + np.ascontiguousarray(maps[name]).tobytes())
        entry = [i, list(sample.object_ids), sample.pose_index, sample.view_index]
        out.append([*entry, digest.hexdigest()[:16]])
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("store")
    parser.add_argument("--json", type=Path, help="write every view's entry here")
    args = parser.parse_args()
    views = fingerprint(args.store)
    total = hashlib.sha256(json.dumps(views).encode()).hexdigest()
    print(f"{len(views)} views, loader digest {total}")
    if args.json:
        args.json.write_text(json.dumps({"views": len(views), "sha256": total, "rows": views}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
