"""Which distributions differ from constraints.txt: CI's newest-allowed run names them, the
ones that can change a store's bytes first.

``moved.py constraints.txt`` compares what is installed with the pins. ``moved.py
constraints.txt --resolved REPORT`` compares instead what pip would install into a fresh
environment (the JSON of ``pip install --dry-run --ignore-installed --report REPORT``) and
exits 3 when nothing would move, so CI can skip building an environment that would be the
pinned one again.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from gpnet_datagen.storage.software import BYTE_DEPENDENCIES, moved_from, pinned_versions

NOTHING_MOVES = 3


def resolved_versions(report: Path) -> dict[str, str]:
    """Distribution name (lower case, ``-`` for ``_``) -> version, from a pip report."""
    resolved = {}
    for item in json.loads(report.read_text())["install"]:
        name = item["metadata"]["name"].lower().replace("_", "-").replace(".", "-")
        resolved[name] = item["metadata"]["version"]
    return resolved


def main() -> int:
    pins = pinned_versions(Path(sys.argv[1]).read_text())
    if "--resolved" in sys.argv:
        resolved = resolved_versions(Path(sys.argv[sys.argv.index("--resolved") + 1]))
        moved = {
            name: (pins[name], version)
            for name, version in sorted(resolved.items())
            if name in pins and pins[name] != version
        }
        unpinned = sorted(n for n in resolved if n not in pins and n != "gpnet-datagen")
        if unpinned:
            print(f"ci: resolved but not in constraints.txt: {', '.join(unpinned)}")
    else:
        moved = moved_from(pins)
        unpinned = []
    byte = [n for n in moved if n in BYTE_DEPENDENCIES]
    rest = [n for n in moved if n not in BYTE_DEPENDENCIES]
    for title, names in (("can change the bytes", byte), ("others", rest)):
        shown = ", ".join(f"{n} {moved[n][0]} -> {moved[n][1]}" for n in names) or "none"
        print(f"ci: moved from constraints.txt, {title}: {shown}")
    if "--resolved" in sys.argv and not moved and not unpinned:
        return NOTHING_MOVES
    return 0


if __name__ == "__main__":
    sys.exit(main())
