"""Draw one labelled view for the README: jet depth, mask outline, label pixels by q.

    python docs/labelled_view.py [STORE] [--view N] [--out docs/labelled-view.png]

Green dots: positive rows (q = 1); red: negative rows; white: the object mask's outline.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from gpnet_datagen.datagen.inspection.overlay import draw_view
from gpnet_datagen.storage.reader import open_dataset


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("store", nargs="?", default="datagen-out.zarr")
    parser.add_argument("--view", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("docs/labelled-view.png"))
    args = parser.parse_args()
    ds = open_dataset(args.store)
    sample = ds[args.view]
    image = draw_view(sample)
    h, w = sample.mask.shape
    ys, xs = np.nonzero(sample.mask)
    pad = 60
    crop = image[
        max(ys.min() - pad, 0) : min(ys.max() + pad, h),
        max(xs.min() - pad, 0) : min(xs.max() + pad, w),
    ]
    cv2.imwrite(
        str(args.out),
        np.concatenate([cv2.resize(crop, (h * crop.shape[1] // crop.shape[0], h)), image], axis=1)
        if crop.size
        else image,
    )
    print(
        f"{args.out}: object {sample.object_id}, pose {sample.pose_index}, "
        f"{len(sample.labels['uv'])} rows, {int(sample.labels['q'].sum())} positive"
    )


if __name__ == "__main__":
    main()
