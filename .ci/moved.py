"""Which installed distributions differ from constraints.txt: CI's newest-allowed run names
them, the ones that can change a store's bytes first."""

from __future__ import annotations

import sys
from pathlib import Path

from gpnet_datagen.storage.software import BYTE_DEPENDENCIES, moved_from, pinned_versions


def main() -> int:
    moved = moved_from(pinned_versions(Path(sys.argv[1]).read_text()))
    byte = [n for n in moved if n in BYTE_DEPENDENCIES]
    rest = [n for n in moved if n not in BYTE_DEPENDENCIES]
    for title, names in (("can change the bytes", byte), ("others", rest)):
        shown = ", ".join(f"{n} {moved[n][0]} -> {moved[n][1]}" for n in names) or "none"
        print(f"ci: moved from constraints.txt, {title}: {shown}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
