"""README.md's and the documentation pages' Python examples run as written, in order, in one
namespace per page; every relative link of README.md, CONTRIBUTING.md and the pages resolves."""

from __future__ import annotations

import os
import re
import unicodedata
from pathlib import Path

import pytest

from conftest import write_small_store

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
# pages whose examples another test runs against a store of its own (tests/test_docs.py)
RUN_ELSEWHERE = {"store-zarr.md"}


def python_blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


def needs_torch(block: str) -> bool:
    return "torch_loader(" in block or "torch_views(" in block or "import torch" in block


def pages() -> list[Path]:
    return sorted(p for p in DOCS.rglob("*.md") if "hooks" not in p.parts)


def run_blocks(tmp_path: Path, monkeypatch, blocks: list[tuple[int, str]], name: str) -> dict:
    """The blocks run in order in one namespace, in a folder holding the quick start's store
    (./datagen-out.zarr)."""
    write_small_store(str(tmp_path / "datagen-out.zarr"), (1,))
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "readme"}
    for number, block in blocks:
        code = compile(block, f"{name} python block {number}", "exec")
        exec(code, namespace)  # noqa: S102 - the documentation's own examples
    return namespace


def test_readme_python_examples_run_as_written(tmp_path, monkeypatch):
    blocks = list(enumerate(python_blocks(README.read_text()), 1))
    assert len(blocks) >= 4, "README lost its Python examples"
    plain = [b for b in blocks if not needs_torch(b[1])]
    namespace = run_blocks(tmp_path, monkeypatch, plain, "README.md")
    assert namespace["record"].grasps.epsilon.ndim == 1
    assert namespace["image"].shape == (*namespace["sample"].depth.shape, 3)
    assert os.path.isdir(tmp_path / "datagen-out.zarr")


def test_readme_torch_example_runs_as_written(tmp_path, monkeypatch):
    pytest.importorskip("torch", reason="the optional torch extra (gpnet-datagen[torch])")
    blocks = list(enumerate(python_blocks(README.read_text()), 1))
    assert any(needs_torch(block) for _, block in blocks), "README lost its torch example"
    namespace = run_blocks(tmp_path, monkeypatch, blocks, "README.md")
    assert namespace["quaternion"].shape[-1] == 4 and namespace["depth"].ndim == 3


def pages_with_examples() -> list[str]:
    return [
        str(p.relative_to(DOCS))
        for p in pages()
        if python_blocks(p.read_text()) and str(p.relative_to(DOCS)) not in RUN_ELSEWHERE
    ]


def test_the_documentation_keeps_its_python_examples():
    # the pages that had README's and design.md's examples still have them
    have = set(pages_with_examples())
    assert {"getting-started.md", "store.md", "training.md", "scenes.md"} <= have, have
    assert {"pipeline/views.md"} <= have, have
    assert all((DOCS / name).is_file() for name in RUN_ELSEWHERE)


@pytest.mark.parametrize("name", pages_with_examples())
def test_a_documentation_page_python_examples_run_as_written(name, tmp_path, monkeypatch):
    blocks = list(enumerate(python_blocks((DOCS / name).read_text()), 1))
    if any(needs_torch(block) for _, block in blocks):
        pytest.importorskip("torch", reason="the optional torch extra (gpnet-datagen[torch])")
    run_blocks(tmp_path, monkeypatch, blocks, f"docs/{name}")  # a block that raises fails it


# ---- links -------------------------------------------------------------------------------

FENCE = re.compile(r"^```.*?^```", flags=re.S | re.M)
CODE = re.compile(r"`[^`\n]*`")
LINK = re.compile(r"!?\[(?:[^\]]|\n)*?\]\(([^)\s]+)\)")
HEADING = re.compile(r"^#{1,6} (.*?)\s*$", flags=re.M)


def slug(text: str) -> str:
    """Python-Markdown's toc slug (MkDocs' anchors), which GitHub's matches for plain headings."""
    text = re.sub(r"`([^`]*)`", r"\1", text)
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)
    text = unicodedata.normalize("NFKD", text).encode("ascii", "ignore").decode()
    text = re.sub(r"[^\w\s-]", "", text).strip().lower()
    return re.sub(r"[-\s]+", "-", text)


def anchors(path: Path) -> set[str]:
    found = set()
    for heading in HEADING.findall(FENCE.sub("", path.read_text())):
        explicit = re.search(r"\{:?\s*#([\w-]+)\s*\}$", heading)
        found.add(explicit.group(1) if explicit else slug(heading))
    return found


def links(path: Path) -> list[str]:
    text = CODE.sub("", FENCE.sub("", path.read_text()))
    return [t for t in LINK.findall(text) if not re.match(r"[a-z][a-z0-9+.-]*:", t)]


def documents() -> list[Path]:
    return [README, ROOT / "CONTRIBUTING.md", *pages()]


@pytest.mark.parametrize("path", documents(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(path):
    bad = []
    for target in links(path):
        file, _, anchor = target.partition("#")
        resolved = (path.parent / file).resolve() if file else path
        if not resolved.exists():
            bad.append(f"{target}: no such file")
        elif anchor and resolved.suffix == ".md" and anchor not in anchors(resolved):
            bad.append(f"{target}: no such heading")
    assert not bad, f"{path.relative_to(ROOT)}: {bad}"


def test_the_product_points_at_nothing_outside_it():
    for path in documents():
        text = path.read_text()
        assert "../shared" not in text and "/work/" not in text, path


def test_the_link_check_finds_a_broken_link(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("# A page\n\n## Its part\n\n[ok](#its-part) [bad](#nothing) [gone](gone.md)\n")
    assert anchors(page) == {"a-page", "its-part"}
    assert links(page) == ["#its-part", "#nothing", "gone.md"]
    heading = "3.2 Stable poses (`workers/mesh/stable_poses.py`)"
    assert slug(heading) == "32-stable-poses-workersmeshstable_posespy"


def test_the_command_line_page_is_made_from_the_parser_datagen_runs():
    import argparse
    import importlib.util

    from gpnet_datagen.datagen.cli import build_parser

    spec = importlib.util.spec_from_file_location("hook", DOCS / "hooks" / "generated.py")
    hook = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hook)
    page = hook.on_page_markdown((DOCS / "cli.md").read_text(), page=None)
    assert hook.CLI_MARKER not in page
    (commands,) = (a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    for name, sub in commands.choices.items():
        assert f"### datagen {name}\n" in page, name
        section = page.split(f"### datagen {name}\n")[1].split("### datagen ")[0]
        for action in sub._actions:
            for option in action.option_strings:
                if option not in ("-h", "--help"):
                    assert f"`{option}`" in section, (name, option)
    api = hook.on_page_markdown((DOCS / "api.md").read_text(), page=None)
    import gpnet_datagen

    names = [n for n in gpnet_datagen.__all__ if not n.startswith("__")]
    assert [line.rsplit(".", 1)[1] for line in api.splitlines() if line.startswith(":::")] == names
