"""A view's two images stacked into one chunk against two chunks, in one run.

    python benchmarks/image_chunks.py STORE [--views 40] [--repeats 7] [--json FILE]

Takes every ``len(ds) // --views``-th view of STORE (its depth steps and instance map, as the
store holds them) and, ``--repeats`` times in alternation, encodes each as schema 5 did (one
chunk per image, blosc and CRC32C each: :func:`storage.chunks.encode_chunk`; schema 6 does
the same, its two chunks end to end in one shard) and as schema 6's first form did (the two
stacked into one (2, H, W) chunk, the stacking included), then decodes those chunks (blosc)
both ways. Prints the least CPU ms per view of each, their ratio (stacked over two) and the
stored bytes of each. The same bytes in, in one process, so the ratio
holds on a loaded machine where wall times between runs do not. Timings only.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("store")
    parser.add_argument("--views", type=int, default=40)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    if args.views < 1 or args.repeats < 1:
        parser.error("--views and --repeats must be at least 1")
    if not Path(args.store).is_dir():
        parser.error(f"{args.store}: no store there (a folder made by datagen run)")
    from gpnet_datagen.datagen.arguments import refuse_unwritable_json

    refuse_unwritable_json(parser, args.json)  # before any measurement
    import numpy as np
    from numcodecs import blosc

    from gpnet_datagen.storage.chunks import encode_chunk
    from gpnet_datagen.storage.reader import open_dataset

    ds = open_dataset(args.store)
    step = max(len(ds) // args.views, 1)
    images = [ds.stored_view(i)[:2] for i in range(0, len(ds), step)][: args.views]

    def two(pair: tuple[np.ndarray, np.ndarray]) -> list[bytes]:
        return [encode_chunk(pair[0]), encode_chunk(pair[1])]

    def one(pair: tuple[np.ndarray, np.ndarray]) -> list[bytes]:
        return [encode_chunk(np.stack(pair))]

    best = {"encode_two": np.inf, "encode_one": np.inf, "decode_two": np.inf, "decode_one": np.inf}
    stored = {}
    for _ in range(args.repeats):
        for name, encode in (("two", two), ("one", one)):
            start = time.thread_time()
            chunks = [encode(pair) for pair in images]
            best[f"encode_{name}"] = min(best[f"encode_{name}"], time.thread_time() - start)
            stored[name] = sum(len(c) for blobs in chunks for c in blobs)
            shapes = [[p[0].shape] * 2 if name == "two" else [(2, *p[0].shape)] for p in images]
            start = time.thread_time()
            for blobs, shape in zip(chunks, shapes, strict=True):
                for blob, s in zip(blobs, shape, strict=True):
                    blosc.decompress(blob[:-4], np.empty(s, np.uint16))
            best[f"decode_{name}"] = min(best[f"decode_{name}"], time.thread_time() - start)
    ms = {k: 1e3 * v / len(images) for k, v in best.items()}
    found = {
        "views": len(images),
        "repeats": args.repeats,
        "cpu_ms_per_view": ms,
        "encode_ratio_one_over_two": ms["encode_one"] / ms["encode_two"],
        "decode_ratio_one_over_two": ms["decode_one"] / ms["decode_two"],
        "stored_bytes_per_view": {k: v / len(images) for k, v in stored.items()},
    }
    print(
        f"{len(images)} views: encode {ms['encode_two']:.3f} ms as two chunks, "
        f"{ms['encode_one']:.3f} as one ({found['encode_ratio_one_over_two']:.3f}x); decode "
        f"{ms['decode_two']:.3f} and {ms['decode_one']:.3f} "
        f"({found['decode_ratio_one_over_two']:.3f}x); {stored['two'] / len(images):.0f} and "
        f"{stored['one'] / len(images):.0f} bytes a view"
    )
    if args.json is not None:
        args.json.write_text(json.dumps(found, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
