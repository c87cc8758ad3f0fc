"""Keys (stored objects) and bytes a store holds per task: per object (its annotation, its
scenes and its commit) and per clutter scene (its scene group and its commit).

    python benchmarks/store_keys.py STORE [--json FILE]

Lists every key of the store (a local folder or any URL ``open_store`` takes) and counts them
by task: ``objects/<id>/...``, ``scenes/<id>/...`` and ``commits/<id>/...`` go to task
``<id>``. Prints the mean, smallest and largest keys per object and per clutter scene, and
the stored bytes per view.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from gpnet_datagen.storage.info import task_keys


def count_keys(url: str) -> dict[str, Any]:
    """Keys and bytes by task kind (:func:`storage.info.task_keys`)."""
    return task_keys(url)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("store")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    found = count_keys(args.store)
    for kind in ("object", "scene"):
        if kind in found:
            f = found[kind]
            print(
                f"{kind}: {f['tasks']} tasks, keys {f['keys_mean']:.1f} "
                f"(min {f['keys_min']}, max {f['keys_max']}), "
                f"{f['bytes_per_view'] / 1e3:.1f} kB per view"
            )
    if args.json is not None:
        args.json.write_text(json.dumps(found, indent=1) + "\n")


if __name__ == "__main__":
    main()
