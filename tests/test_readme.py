"""README.md's Python examples run as written, in order, in one namespace."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from conftest import write_small_store

README = Path(__file__).resolve().parents[1] / "README.md"


def python_blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


def needs_torch(block: str) -> bool:
    return "torch_loader(" in block


def run_blocks(tmp_path: Path, monkeypatch, blocks: list[str]) -> dict:
    """The blocks run in order in one namespace, in a folder holding the quick start's store
    (./datagen-out.zarr)."""
    write_small_store(str(tmp_path / "datagen-out.zarr"), (1,))
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "readme"}
    for number, block in blocks:
        code = compile(block, f"README.md python block {number}", "exec")
        exec(code, namespace)  # noqa: S102 - the README's own examples
    return namespace


def test_readme_python_examples_run_as_written(tmp_path, monkeypatch):
    blocks = list(enumerate(python_blocks(README.read_text()), 1))
    assert len(blocks) >= 4, "README lost its Python examples"
    namespace = run_blocks(tmp_path, monkeypatch, [b for b in blocks if not needs_torch(b[1])])
    assert namespace["record"].grasps.epsilon.ndim == 1
    assert namespace["image"].shape == (*namespace["sample"].depth.shape, 3)
    assert os.path.isdir(tmp_path / "datagen-out.zarr")


def test_readme_torch_example_runs_as_written(tmp_path, monkeypatch):
    pytest.importorskip("torch", reason="the optional torch extra (gpnet-datagen[torch])")
    blocks = list(enumerate(python_blocks(README.read_text()), 1))
    assert any(needs_torch(block) for _, block in blocks), "README lost its torch example"
    namespace = run_blocks(tmp_path, monkeypatch, blocks)
    assert namespace["quaternion"].shape[-1] == 4 and namespace["depth"].ndim == 3
