"""The store's plain-zarr reader (docs/store-zarr.md) runs as written and prints what the
page says."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import pytest

from conftest import moved_from_pins, write_small_store
from gpnet_datagen.storage.writer import write_failure

PAGE = Path(__file__).resolve().parents[1] / "docs" / "store-zarr.md"


@pytest.mark.pinned
def test_reading_a_store_with_zarr_alone_prints_what_the_docs_say(tmp_path, monkeypatch):
    section = PAGE.read_text()
    script = re.search(r"```python\n(.*?)```", section, flags=re.S).group(1)
    printed = re.search(r"it prints:\n\n```\n(.*?)```", section, flags=re.S).group(1)
    assert "gpnet_datagen" not in script.replace('attrs["gpnet_datagen"]', "")
    store = write_small_store(str(tmp_path / "datagen-out.zarr"), (1, 3))
    write_failure(store, "168", "object", "non_finite_vertices", "NaN vertices", source="168.urdf")
    monkeypatch.chdir(tmp_path)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(script, "docs/store-zarr.md", "exec"), {"__name__": "docs"})  # noqa: S102
    assert out.getvalue() == printed, moved_from_pins()
