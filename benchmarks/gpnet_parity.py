"""The authors' own reader against an export: their ``Dataset`` (AuCoRoboticsMU/GP-net
``src/data.py``) and ``depth_encoding`` (``src/utils.py``) run on the exported folder, compared
with this package's dense targets and ``encode_depth``, view by view.

    python benchmarks/gpnet_parity.py GPNET_SRC EXPORT STORE

GPNET_SRC is the ``src`` folder of a GP-net checkout (their code is imported from there, not
shipped here); it needs matplotlib and torch, which their code imports. Prints the views and
label pixels compared, the worst quaternion mismatch (1 - |dot|) and in how many views the two
encodings are identical; exits 1 on any disagreement.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from gpnet_datagen.storage.loaders.transforms import encode_depth
from gpnet_datagen.storage.reader import open_dataset


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("gpnet_src", help="the src folder of an AuCoRoboticsMU/GP-net checkout")
    parser.add_argument("export", help="a folder written by datagen export --format gpnet")
    parser.add_argument("store", help="the store it was exported from")
    args = parser.parse_args()
    sys.path.insert(0, args.gpnet_src)
    import matplotlib  # noqa: F401 - their utils.py needs it
    from data import Dataset  # their src/data.py

    ds, theirs = open_dataset(args.store), Dataset(args.export)
    if len(theirs) != len(ds):
        print(f"their Dataset counts {len(theirs)} views, the store {len(ds)}")
        return 1
    worst, pixels, same, bad = 0.0, 0, 0, []
    for i in range(len(ds)):
        x, y = theirs._get_ground_truth_data(i)[:2]  # two or three values (docs/export.md)
        sample, t = ds[i], ds.dense_targets(i)
        at = t["has_label"]
        if not (
            np.array_equal(y[..., 0] == 1, at)
            and np.array_equal(y[at, 1], t["q"][at])
            and np.array_equal(y[at, 6].astype(np.float32), t["width"][at])
        ):
            bad.append(i)
        u, v = sample.labels["uv"].T
        dots = np.abs(np.sum(y[v, u, 2:6] * t["quaternion"][v, u], axis=1))
        worst = max(worst, float(1 - dots.min())) if len(dots) else worst
        pixels += len(u)
        same += np.array_equal(encode_depth(sample.depth), x)
    print(
        f"{len(ds)} views, {pixels} label pixels: y_true differs in {len(bad)} views "
        f"{bad[:5]}; worst 1 - |dot| {worst:.1e}; input encoding identical in {same}/{len(ds)}"
    )
    return 0 if not bad and worst < 1e-6 and same == len(ds) else 1


if __name__ == "__main__":
    raise SystemExit(main())
