"""``datagen report``: an offline HTML page with figures, opened in a real headless Chromium."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial import ConvexHull

from conftest import small_config, write_small_store
from gpnet_datagen.datagen.cli import main
from gpnet_datagen.datagen.inspection.overlay import gripper_outline
from gpnet_datagen.render.cameras import project
from gpnet_datagen.storage.info import store_info
from gpnet_datagen.storage.reader import open_dataset
from gpnet_datagen.storage.records import object_record
from gpnet_datagen.storage.writer import write_failure
from gpnet_datagen.workers.frames import matrix_from_wxyz

CONFIG = small_config()
WINDOW = (1500, 1700)


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> str:
    url = str(tmp_path_factory.mktemp("report") / "run.zarr")
    handle = write_small_store(url, (3, 8))
    write_failure(
        handle, "broken", "object", "non_finite_vertices", "9 vertices are NaN", source="broken.obj"
    )
    return url


@pytest.fixture(scope="module")
def report(store, tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("page")
    audit = folder / "audit.json"
    assert main(["audit", store, "--sample", "6", "-q", "--out", str(audit)]) == 0
    assert main(["report", store, "--out", str(folder / "site"), "--audit", str(audit)]) == 0
    return folder / "site"


def test_report_writes_the_page_and_its_figures(store, report):
    page = (report / "index.html").read_text()
    sources = re.findall(r'src="([^"]+)"', page)
    assert sorted(sources) == sorted(
        [
            "views.png",
            "epsilon.png",
            "rows_per_view.png",
            "positive_fraction.png",
            "audit.png",
            "calibration.png",
        ]
    )
    for name in sources:
        image = cv2.imread(str(report / name))
        assert image is not None and image.shape[0] > 100 and image.shape[1] > 300, name
    # offline: nothing outside the folder is referenced
    assert not re.search(r"(https?:)?//", page.replace("<!doctype html>", ""))
    info = store_info(store)
    for key in ("views", "label_rows", "grasps", "stable_poses"):
        assert f"<td>{info[key]:,}</td>" in page, key
    assert "non_finite_vertices" in page and "Physics audit" in page
    for stratum in ("positive", "free_negative", "colliding_negative"):
        assert f"<th>{stratum}</th>" in page
    assert "object sizes, largest extent" in page and "dropped by the settle" in page


def test_the_page_and_its_figures_get_the_users_umask(store, tmp_path):
    """index.html was written 0600 (a temporary file renamed) beside 0644 PNGs: a page a
    web server or a colleague could not read."""
    old = os.umask(0o022)
    try:
        assert main(["report", store, "--out", str(tmp_path / "site"), "--views", "2"]) == 0
    finally:
        os.umask(old)
    modes = {p.name: p.stat().st_mode & 0o777 for p in (tmp_path / "site").iterdir()}
    assert modes["index.html"] == 0o644 and set(modes.values()) == {0o644}, modes


def test_view_grid_has_a_tile_per_sample_view(store, tmp_path):
    assert main(["report", store, "--out", str(tmp_path), "--views", "5"]) == 0
    grid = cv2.imread(str(tmp_path / "views.png"))
    assert grid.shape[:2] == (2 * 270 + 4, 4 * 360 + 3 * 4)  # 5 tiles on 4 columns
    assert not (tmp_path / "audit.png").exists()


def test_gripper_outline_straddles_the_contacts(store):
    """Geometry, not figures: in the frame a label row gives (its TCP back-projected from
    (tcp_uv, tcp_depth), its quaternion), the grasp's two contacts lie on the closing axis at
    -w/2 and +w/2, between the open fingers; so the contacts' pixels lie inside the convex
    hull of the drawn fingers' corners (a wrong quaternion order or frame puts them
    elsewhere)."""
    ds = open_dataset(store)
    gripper = CONFIG.annotation.gripper
    checked = 0
    for commit in ds.objects:
        record = object_record(ds.object_group(commit.id))
        for index in list(ds.object_views(commit.id))[:6]:
            sample = ds[index]
            T_camera_object = (
                np.linalg.inv(sample.T_world_camera)
                @ (record.stable_poses.transforms[sample.pose_index])
            )
            k = sample.intrinsics
            for row, gid in enumerate(sample.labels["grasp_id"]):
                width = record.grasps.widths[gid]
                if width >= gripper.opening:
                    continue  # contacts outside the open fingers
                contacts = record.grasps.contacts[gid] @ T_camera_object[:3, :3].T
                contacts += T_camera_object[:3, 3]
                (u, v), depth = sample.labels["tcp_uv"][row], sample.labels["tcp_depth"][row]
                tcp = np.array([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], 1.0]) * depth
                R_camera_grasp = matrix_from_wxyz(sample.labels["quaternion"][row])
                in_grasp = (contacts - tcp) @ R_camera_grasp  # (2, 3), grasp frame
                # float32 rows: about 0.1 mm of rounding in the TCP and the quaternion
                assert np.allclose(np.abs(in_grasp[:, 0]), width / 2, atol=5e-4), in_grasp
                assert np.allclose(in_grasp[:, 1:], 0.0, atol=5e-4), in_grasp
                assert in_grasp[0, 0] * in_grasp[1, 0] < 0, in_grasp  # one either side
                segments = gripper_outline(sample, gripper, row)
                assert segments.shape == (36, 2, 2)
                fingers = ConvexHull(segments[:24].reshape(-1, 2))  # both fingers' corners
                pixels = project(contacts, k)
                distance = pixels @ fingers.equations[:, :2].T + fingers.equations[:, 2]
                assert np.all(distance.max(axis=1) < 0.5), (row, distance.max(axis=1))
                checked += 1
    assert checked > 30


def test_report_refuses_bad_input(store, tmp_path, capsys):
    assert main(["report", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 1
    assert "not a gpnet-datagen store" in capsys.readouterr().err
    bad = tmp_path / "audit.json"
    bad.write_text("{}")
    assert main(["report", store, "--out", str(tmp_path / "o"), "--audit", str(bad)]) == 2
    assert "cannot read audit" in capsys.readouterr().err


def _chromium() -> str:
    """The headless browser the report test needs; its absence is a failure, not a skip."""
    for name in ("chromium", "chromium-browser"):
        path = shutil.which(name)
        if path:
            return path
    pytest.fail(
        "the report test opens the page in a real browser: install Debian's chromium package "
        "(apt-get install chromium; .ci/run does it)"
    )


def _headless(chromium: str, profile: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [
            chromium,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--hide-scrollbars",
            "--host-resolver-rules=MAP * ~NOTFOUND",
            f"--user-data-dir={profile}",
            f"--window-size={WINDOW[0]},{WINDOW[1]}",
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_report_opens_offline_in_chromium_and_shows_the_grid(report, tmp_path):
    chromium = _chromium()
    url = (report / "index.html").as_uri()
    dom = _headless(chromium, tmp_path / "profile", "--dump-dom", url)
    assert dom.returncode == 0, dom.stderr[-2000:]
    loaded = re.search(r'data-images-loaded="(\d+)"', dom.stdout)
    assert loaded and int(loaded.group(1)) == 6, dom.stdout[:500]

    shot = tmp_path / "screenshot.png"
    run = _headless(chromium, tmp_path / "profile", f"--screenshot={shot}", url)
    assert run.returncode == 0 and shot.exists(), run.stderr[-2000:]
    screen = cv2.imread(str(shot))
    assert screen.shape[:2] == (WINDOW[1], WINDOW[0])
    grid = cv2.imread(str(report / "views.png"))
    first_tile = grid[:270, :360]  # drawn at its natural size in a 1500 px window
    match = cv2.matchTemplate(screen, first_tile, cv2.TM_CCOEFF_NORMED)
    assert match.max() > 0.9, match.max()
    shutil.copy(shot, report / "screenshot.png")


def test_a_long_caption_fits_its_tile():
    """The scene tiles' captions ran past the tile's edge."""
    from gpnet_datagen.datagen.inspection.figures import FONT, caption, fit_text

    text = "scene-000123 (sideboard) view 17: 5 objects, 1,234 rows, 567 q=1"
    width = 360 - 12
    assert cv2.getTextSize(text, FONT, 0.5, 1)[0][0] > width  # too long at the old size
    lines, scale = fit_text(text, width)
    assert " ".join(lines) == text
    assert all(cv2.getTextSize(line, FONT, scale, 1)[0][0] <= width for line in lines)
    tile = caption(np.full((270, 360, 3), 255, np.uint8), text)
    assert tile.shape == (270, 360, 3)
    assert fit_text("short", width) == (["short"], 0.5)  # a caption that fits stays as it was
