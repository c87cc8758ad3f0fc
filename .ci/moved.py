"""Which installed distributions differ from constraints.txt: CI's newest-allowed run names
them, the ones that can change a store's bytes first."""

from __future__ import annotations

import sys
from importlib import metadata
from pathlib import Path

from gpnet_datagen.storage.software import BYTE_DEPENDENCIES


def normal(name: str) -> str:
    return name.lower().replace("_", "-").replace(".", "-")


def main() -> int:
    pins = {}
    for line in Path(sys.argv[1]).read_text().splitlines():
        name, _, version = line.split("#")[0].strip().partition("==")
        if version:
            pins[normal(name)] = version.strip()
    installed = {normal(d.metadata["Name"]): d.version for d in metadata.distributions()}
    moved = {
        name: (pins.get(name, "not pinned"), version)
        for name, version in installed.items()
        if name not in {"gpnet-datagen", "pip"} and pins.get(name) != version
    }
    byte = [n for n in BYTE_DEPENDENCIES if n in moved]
    rest = sorted(n for n in moved if n not in byte)
    for title, names in (("can change the bytes", byte), ("others", rest)):
        shown = ", ".join(f"{n} {moved[n][0]} -> {moved[n][1]}" for n in names) or "none"
        print(f"ci: moved from constraints.txt, {title}: {shown}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
