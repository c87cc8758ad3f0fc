"""One import namespace and a store that plain zarr reads without a warning."""

from __future__ import annotations

import os
import subprocess
import sys
import warnings
import zipfile
from pathlib import Path

import pytest
import zarr

from conftest import catalogue_urdf, small_config
from gpnet_datagen.storage.writer import create_store, write_failure, write_object

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("datagen", "workers", "schemas", "render", "storage")


def outside_checkout(code: str, cwd: Path) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter whose working directory is not the checkout, so
    that only what the installed distribution provides is importable."""
    return subprocess.run(
        [sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, timeout=120
    )


def test_installed_distribution_has_one_top_level_name(tmp_path):
    code = (
        "import importlib.metadata as m, importlib.util as u\n"
        "d = m.distribution('gpnet-datagen')\n"
        "print(d.read_text('top_level.txt').split())\n"
        f"print([n for n in {FOLDERS!r} if u.find_spec(n) is not None])\n"
        "import gpnet_datagen, sys\n"
        "print(sorted(gpnet_datagen.__all__)[:3], 'ray' in sys.modules, 'torch' in sys.modules)\n"
        "print('trimesh' in sys.modules, 'pybullet' in sys.modules)\n"
        "names, listed = gpnet_datagen.__all__, set(dir(gpnet_datagen))\n"
        "missing = [n for n in names if getattr(gpnet_datagen, n, None) is None]\n"
        "print(missing, 'trimesh' in sys.modules, set(names) <= listed)\n"
        "print(gpnet_datagen.workers.annotate.__name__)\n"
    )
    out = outside_checkout(code, tmp_path)
    assert out.returncode == 0, out.stderr
    top, importable, api, geometry, names, subpackage = out.stdout.splitlines()
    assert top == "['gpnet_datagen']"
    assert importable == "[]"
    assert api.endswith("False False"), "importing the package must import neither Ray nor torch"
    assert geometry == "False False", "nor the geometry stack: its names load on first use"
    assert names == "[] True True", names  # every public name resolves, and dir() lists it
    assert subpackage == "gpnet_datagen.workers.annotate"  # a subpackage, as an attribute


def docker_build_context(folder: Path) -> Path:
    """What ``docker/Dockerfile``'s build stage copies, copied into ``folder``: a regular wheel
    built from it is the one the image installs."""
    import shutil

    text = (ROOT / "docker" / "Dockerfile").read_text()
    build_stage = text.split("FROM ")[1]
    for line in build_stage.splitlines():
        if line.startswith("COPY "):
            *sources, target = line.split()[1:]
            for source in sources:
                dest = folder / (source if target.endswith("/") else target)
                if (ROOT / source).is_dir():
                    shutil.copytree(
                        ROOT / source, dest, ignore=shutil.ignore_patterns("__pycache__")
                    )
                else:
                    dest.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copy(ROOT / source, dest)
    return folder


def test_a_regular_wheel_from_the_docker_context_holds_only_gpnet_datagen(tmp_path):
    context = docker_build_context(tmp_path / "src")
    out = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q"]
        + ["-w", str(tmp_path), str(context)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    (wheel,) = tmp_path.glob("gpnet_datagen-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"gpnet_datagen"}
    for folder in FOLDERS:
        assert f"gpnet_datagen/{folder}/__init__.py" in names
    assert "gpnet_datagen/__init__.py" in names
    assert not any(n.startswith("gpnet_datagen/tests/") for n in names)
    # installed (no editable finder involved: the target folder comes first on the path), the
    # package imports and its command line runs
    target = tmp_path / "site"
    out = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target)]
        + [str(wheel)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    code = (
        "import gpnet_datagen, subprocess, sys\n"
        "print(gpnet_datagen.__file__)\n"
        "from gpnet_datagen.datagen.cli import main\n"
        "sys.exit(main(['validate', 'nowhere.zarr']))\n"
    )
    env = os.environ | {"PYTHONPATH": str(target)}
    run = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert run.stdout.startswith(str(target)), run.stdout + run.stderr
    assert run.returncode == 1 and "no run manifest" in run.stdout


def test_plain_zarr_walk_lists_every_array_without_a_warning(tmp_path):
    url = tmp_path / "walk.zarr"
    config = small_config()
    store = create_store(url, config, 0)
    from gpnet_datagen.render import render_views
    from gpnet_datagen.workers import annotate_object

    record = annotate_object(catalogue_urdf(1), config.annotation, 0)
    views = render_views(record, config.cameras, config.render, 0, 0.0)
    write_object(store, record, views)
    write_failure(
        store, "broken", "object", "no_faces", "the mesh has no faces", source="broken.obj"
    )
    half = record.model_copy(update={"object_id": "half"})

    class Died(Exception):
        pass

    def die_after_some(name: str) -> None:
        if name == "grasps/epsilon":
            raise Died

    with pytest.raises(Died):
        write_object(
            store,
            half,
            [v.model_copy(update={"group_id": "half"}) for v in views],
            on_array=die_after_some,
        )

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        root = zarr.open_group(str(url), mode="r")
        members = dict(root.members(max_depth=None))
    arrays = {name for name, node in members.items() if isinstance(node, zarr.Array)}
    assert "scenes/001/images" in arrays and "scenes/001/label_floats" in arrays
    assert "objects/001/packed" in arrays and "scenes/001/packed" in arrays
    assert members["commits/001"].attrs["commit"]["status"] == "ok"
    assert members["commits/broken"].attrs["commit"]["reason"] == "no_faces"
    assert "commits/half" not in members  # the half-written object has no commit
    from gpnet_datagen import open_dataset, store_info, validate_store

    assert [c.id for c in open_dataset(url).objects] == ["001"]
    assert store_info(url)["objects_failed"] == 1
    assert validate_store(url) == []


def test_the_type_checkers_imports_are_the_lazy_public_names():
    """``__init__.py`` lists each public name three times: its TYPE_CHECKING imports (for
    type checkers), ``_EXPORTS`` (what loads on first use) and ``__all__``. They agree."""
    import ast

    import gpnet_datagen

    tree = ast.parse((ROOT / "__init__.py").read_text())
    (block,) = [
        node
        for node in tree.body
        if isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING"
    ]
    imported = {
        alias.name: node.module
        for node in block.body
        if isinstance(node, ast.ImportFrom)
        for alias in node.names
    }
    assert imported == gpnet_datagen._EXPORTS
    assert set(gpnet_datagen.__all__) == {*imported, "__version__"}
