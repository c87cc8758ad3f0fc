"""Draw one labelled view for the README: jet depth, mask outline, label pixels by q.

    python docs/labelled_view.py [STORE] [--view N] [--out docs/labelled-view.png]

Green dots: positive rows (q = 1); red: negative rows; white: the object mask's outline.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from storage.reader import open_dataset
from storage.transforms import jet


def draw(sample) -> np.ndarray:
    image = jet(sample.depth)
    outline, _ = cv2.findContours(
        sample.mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE
    )
    cv2.drawContours(image, outline, -1, (255, 255, 255), 1)
    for (u, v), q in zip(sample.labels["uv"], sample.labels["q"], strict=True):
        cv2.circle(image, (int(u), int(v)), 2, (0, 200, 0) if q else (0, 0, 230), -1)
    return image


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("store", nargs="?", default="datagen-out.zarr")
    parser.add_argument("--view", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("docs/labelled-view.png"))
    args = parser.parse_args()
    ds = open_dataset(args.store)
    sample = ds[args.view]
    image = draw(sample)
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
