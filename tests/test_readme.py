"""README.md's Python examples run as written, in order, in one namespace."""

from __future__ import annotations

import importlib.util
import os
import re
from pathlib import Path

from conftest import write_small_store

README = Path(__file__).resolve().parents[1] / "README.md"


def python_blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


def test_readme_python_examples_run_as_written(tmp_path, monkeypatch):
    blocks = python_blocks(README.read_text())
    assert len(blocks) >= 4, "README lost its Python examples"
    # the examples read the quick start's store, ./datagen-out.zarr
    write_small_store(str(tmp_path / "datagen-out.zarr"), (1,))
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "readme"}
    torch = importlib.util.find_spec("torch") is not None
    for number, block in enumerate(blocks, 1):
        code = compile(block, f"README.md python block {number}", "exec")
        if "torch_loader(" in block and not torch:
            continue  # needs the optional torch extra (gpnet-datagen[torch]), not installed
        exec(code, namespace)  # noqa: S102 - the README's own examples
    assert namespace["record"].grasps.epsilon.ndim == 1
    assert namespace["image"].shape == (*namespace["sample"].depth.shape, 3)
    assert os.path.isdir(tmp_path / "datagen-out.zarr")
    if torch:
        assert namespace["quaternion"].shape[-1] == 4
