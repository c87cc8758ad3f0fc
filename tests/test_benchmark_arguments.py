"""The focused benchmarks refuse a bad argument with one line and exit 2 before any
measurement: a --json that cannot be written would lose the figures at the end."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.mark.parametrize(
    "script, args, named",
    [
        ("phase_floors.py", ["--json", "/nonexistent-folder/x.json"], "--json"),
        ("phase_floors.py", ["--repeats", "0"], "--repeats"),
        ("validate_write_shares.py", ["--json", "/nonexistent-folder/x.json"], "--json"),
        ("settle_rest_test.py", ["--json", "/nonexistent-folder/x.json"], "--json"),
        ("settle_rest_test.py", ["--piles", "0"], "--piles"),
        ("scan_scene_floors.py", ["--json", "/nonexistent-folder/x.json"], "--json"),
        ("scan_scene_floors.py", ["--scenes", "0"], "--scenes"),
        ("image_chunks.py", ["/nonexistent-store.zarr"], "no store there"),
        ("render_shares.py", ["--json", "/nonexistent-folder/x.json"], "--json"),
        ("render_shares.py", ["--objects", "0"], "--objects"),
        ("validate_write_shares.py", ["--repeats", "0"], "--repeats"),
        ("image_chunks.py", [".", "--json", "/nonexistent-folder/x.json"], "--json"),
    ],
)
def test_a_bad_argument_exits_2_with_one_line_before_any_work(script, args, named, tmp_path):
    done = subprocess.run(
        [sys.executable, str(BENCHMARKS / script), *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert done.returncode == 2 and named in done.stderr.splitlines()[-1], done.stderr
    assert done.stdout == "" and not any(tmp_path.iterdir())
