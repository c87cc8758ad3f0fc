"""The Zarr store: layout, atomic commits, validation, reading, targets and transforms."""

from __future__ import annotations

import dataclasses
import json
import pickle
import re
import uuid
from pathlib import Path

import google_crc32c
import numpy as np
import pytest

from conftest import catalogue_urdf
from gpnet_datagen.render import iter_views, render_views
from gpnet_datagen.schemas import MeshError
from gpnet_datagen.schemas.config import RunConfig
from gpnet_datagen.schemas.manifest import SCHEMA_VERSION
from gpnet_datagen.storage.checks.data_digest import data_digest
from gpnet_datagen.storage.checks.validate import validate_store
from gpnet_datagen.storage.info import store_info
from gpnet_datagen.storage.layout import DEPTH_UNIT
from gpnet_datagen.storage.loaders.targets import dense_targets
from gpnet_datagen.storage.loaders.transforms import jet, kinect_noise
from gpnet_datagen.storage.reader import open_dataset
from gpnet_datagen.storage.records import object_record
from gpnet_datagen.storage.store import open_store
from gpnet_datagen.storage.writer import StoreError, create_store, write_failure, write_object
from gpnet_datagen.workers import annotate_object

CONFIG = RunConfig.model_validate(
    {
        "annotation": {"sampling": {"target_grasps": 40}, "stable_poses": {"max_poses": 2}},
        "cameras": {"views_per_pose": 3},
    }
)


def annotated(index: int, seed: int = 0):
    record = annotate_object(catalogue_urdf(index), CONFIG.annotation, seed)
    views = render_views(record, CONFIG.cameras, CONFIG.render, seed, 0.0)
    return record, views


@pytest.fixture(scope="module")
def objects():
    return [annotated(1), annotated(3)]


@pytest.fixture(params=["local", "memory"])
def url(request, tmp_path) -> str:
    if request.param == "local":
        return str(tmp_path / "run.zarr")
    return f"memory://test-{uuid.uuid4().hex}"


def write_all(url, objects, seed=0):
    store = create_store(url, CONFIG, seed)
    commits = [write_object(store, record, views) for record, views in objects]
    return store, commits


def test_round_trip_of_views_labels_and_records(url, objects):
    store, commits = write_all(url, objects)
    ds = open_dataset(url)
    assert len(ds) == sum(len(views) for _, views in objects)
    assert [c.id for c in ds.objects] == ["001", "003"]
    i = 0
    for record, views in objects:
        for view in views:
            sample = ds[i]
            i += 1
            assert (sample.object_id, sample.pose_index, sample.view_index) == (
                view.group_id,
                view.pose_index,
                view.view_index,
            )
            assert sample.depth.dtype == np.float32
            assert np.max(np.abs(sample.depth - view.depth)) <= DEPTH_UNIT / 2 + 1e-6
            np.testing.assert_array_equal(sample.mask, view.mask)
            np.testing.assert_array_equal(sample.intrinsics, view.intrinsics)
            np.testing.assert_array_equal(sample.T_world_camera, view.T_world_camera)
            for name, value in view.labels:
                np.testing.assert_array_equal(sample.labels[name], value, err_msg=name)
        stored = object_record(ds.object_group(record.object_id))
        for name in ("vertices", "faces"):
            np.testing.assert_array_equal(getattr(stored, name), getattr(record, name))
        np.testing.assert_array_equal(stored.grasps.contacts, record.grasps.contacts)
        np.testing.assert_array_equal(stored.hinge.free, record.hinge.free)
        assert stored.checksum == record.checksum and stored.scale == record.scale
    assert ds[-1].object_id == "003"
    with pytest.raises(IndexError):
        ds[len(ds)]


def test_root_attributes_hold_the_run(url, objects):
    write_all(url, objects[:1], seed=7)
    manifest = open_dataset(url).manifest
    assert manifest.seed == 7 and manifest.schema_version == SCHEMA_VERSION
    assert manifest.config == CONFIG and manifest.config_digest == CONFIG.digest()
    assert manifest.package_version


def test_store_of_another_run_is_refused(url, objects):
    write_all(url, objects[:1])
    create_store(url, CONFIG, 0)  # the same run reopens
    with pytest.raises(StoreError, match="config"):
        create_store(url, RunConfig(), 0)
    with pytest.raises(StoreError, match="seed"):
        create_store(url, CONFIG, 1)


def test_only_committed_objects_are_seen(url, objects):
    store, _ = write_all(url, objects)
    from gpnet_datagen.storage.layout import commit_key
    from gpnet_datagen.storage.store import delete_key

    delete_key(store, commit_key("003"))  # as if the task died before its commit
    ds = open_dataset(url)
    assert [c.id for c in ds.objects] == ["001"]
    assert store_info(url)["objects_ok"] == 1
    assert validate_store(url) == []


def test_rewriting_an_object_gives_identical_bytes(tmp_path, objects):
    url = tmp_path / "a.zarr"
    store, _ = write_all(url, objects)

    def snapshot(root: Path) -> dict[str, bytes]:
        return {str(p.relative_to(root)): p.read_bytes() for p in root.rglob("*") if p.is_file()}

    before = snapshot(url)
    write_object(store, *objects[0])  # a re-run of the task
    assert snapshot(url) == before
    other = tmp_path / "b.zarr"
    write_all(other, objects[::-1])  # another order, same bytes
    assert snapshot(other) == before
    streamed = tmp_path / "c.zarr"  # views encoded one by one as a generator yields them
    store = create_store(streamed, CONFIG, 0)
    for record, _ in objects:
        write_object(store, record, iter_views(record, CONFIG.cameras, CONFIG.render, 0, 0.0))
    assert snapshot(streamed) == before


def test_a_stream_with_a_foreign_view_removes_nothing(tmp_path, objects):
    """A generator of views is consumed before anything is removed: a view of another
    object refuses the write and leaves the committed object as it was."""
    store, _ = write_all(tmp_path / "a.zarr", objects)
    (record, views), (_, others) = objects

    def stream():
        yield from views[:2]
        yield others[0]

    with pytest.raises(ValueError, match="another object"):
        write_object(store, record, stream())
    assert validate_store(tmp_path / "a.zarr") == []
    assert len(open_dataset(tmp_path / "a.zarr").object_views(record.object_id)) == len(views)


def test_failures_are_recorded_with_their_reason(url, objects):
    store, _ = write_all(url, objects[:1])
    with pytest.raises(MeshError) as info:
        annotate_object(catalogue_urdf(168), CONFIG.annotation, 0)
    err = info.value
    write_failure(
        store,
        err.object_id,
        "object",
        str(err.reason),
        err.message,
        source=str(catalogue_urdf(168)),
    )
    summary = store_info(url)
    assert summary["objects_failed"] == 1
    assert summary["failures"] == [{"object": "168", "reason": "non_finite_vertices"}]
    assert len(open_dataset(url).failures) == 1


def test_info_keys_counts_and_size(tmp_path, objects):
    url = tmp_path / "s.zarr"
    _, commits = write_all(url, objects)
    info = store_info(url)
    assert list(info) == [
        "objects_ok",
        "objects_failed",
        "failures",
        "stable_poses",
        "dropped_poses",
        "capped_objects",
        "object_extent_m",
        "grasps",
        "views",
        "label_rows",
        "positive_rows",
        "depth_rule_dropped",
        "scenes",
        "scenes_failed",
        "scene_failures",
        "scene_supports",
        "scene_objects",
        "scene_bodies",
        "scene_contact_error_mm",
        "scene_views",
        "scene_label_rows",
        "scene_positive_rows",
        "bytes",
        "bytes_per_view",
        "gripper",
        "software",
    ]
    assert list(store_info(url, with_digest=True))[-1] == "data_sha256"
    assert info["scenes"] == info["scene_views"] == 0 and info["scene_supports"] == {}
    assert info["scene_bodies"] == {} and info["scene_contact_error_mm"] == 0.0
    views = [v for _, vs in objects for v in vs]
    assert info["views"] == len(views)
    assert info["label_rows"] == sum(len(v.labels) for v in views)
    assert info["positive_rows"] == sum(int(v.labels.q.sum()) for v in views)
    assert info["grasps"] == sum(len(r.grasps) for r, _ in objects)
    assert info["bytes_per_view"] <= 250_000
    files = [p for f in ("objects", "scenes") for p in (url / f / "001").rglob("*") if p.is_file()]
    assert len(files) == 12  # packed small arrays and shards: not growing with views or poses


def test_validate_names_the_view_of_a_flipped_byte_and_a_truncated_shard(tmp_path, objects):
    url = tmp_path / "v.zarr"
    write_all(url, objects)
    assert validate_store(url) == []
    shard = url / "scenes" / "003" / "images" / "c" / "0" / "0" / "0" / "0"
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0x40
    shard.write_bytes(bytes(data))
    problems = validate_store(url)
    assert problems and all(p.group_id == "003" for p in problems)
    flipped = [p for p in problems if p.view is not None]
    message = "scenes/003/images: the view's chunk cannot be read (ValueError: Stored and computed"
    assert flipped and all(p.message.startswith(message) for p in flipped)
    other = url / "scenes" / "001" / "images" / "c" / "0" / "0" / "0" / "0"
    other.write_bytes(other.read_bytes()[: other.stat().st_size // 3])
    problems = validate_store(url)
    assert {p.group_id for p in problems} == {"001", "003"}
    assert any(p.group_id == "001" and p.view is not None for p in problems)


def test_validate_finds_an_image_shard_whose_chunks_are_sound_but_not_the_committed_ones(
    tmp_path, objects
):
    """Every chunk of the rewritten shard decodes, with a right CRC32C of its own, to the
    committed view (here: view 0's depth steps recompressed at another blosc level), so no
    view's check fails; only the commit's digest of the stored chunks tells the shard is not the one
    the task wrote."""
    from numcodecs import blosc

    from gpnet_datagen.storage.chunks import shard as make_shard

    url = tmp_path / "v.zarr"
    write_all(url, objects[:1])
    assert validate_store(url) == []
    path = url / "scenes" / "001" / "images" / "c" / "0" / "0" / "0" / "0"
    data = path.read_bytes()
    n = 2 * len(open_dataset(url))  # chunks: a view's depth steps, then its instance map
    index = np.frombuffer(data[-16 * n - 4 : -4], "<u8").reshape(n, 2)
    chunks = [data[o : o + size] for o, size in index.tolist()]
    images = np.empty(int.from_bytes(chunks[0][4:8], "little") // 2, np.uint16)  # its nbytes
    blosc.decompress(chunks[0][:-4], images)
    again = blosc.compress(images, b"zstd", 5, blosc.SHUFFLE, blosc.AUTOBLOCKS, 2)
    assert again != chunks[0][:-4]
    chunks[0] = again + np.uint32(google_crc32c.value(again)).tobytes()
    path.write_bytes(make_shard(chunks))
    problems = validate_store(url)
    assert [(p.group_id, p.view, p.message) for p in problems] == [
        ("001", None, "scenes/001/images: content differs from its commit")
    ]


def test_validate_finds_a_record_that_breaks_the_schema(tmp_path, objects):
    url = tmp_path / "bad.zarr"
    store, _ = write_all(url, objects[:1])
    import zarr

    floats = zarr.open_array(store, path="scenes/001/label_floats", mode="r+")
    column = floats[...]
    column[0, 1] = 1.5  # epsilon out of [0, 1]
    floats[...] = column
    problems = validate_store(url)
    assert any(p.view == 0 and "epsilon" in p.message for p in problems)


def test_dense_targets_follow_the_rows_and_mark_off_object_pixels_negative(tmp_path, objects):
    url = tmp_path / "t.zarr"
    write_all(url, objects[:1])
    ds = open_dataset(url)
    sample = ds[1]
    maps = dense_targets(sample)
    u, v = sample.labels["uv"][:, 0], sample.labels["uv"][:, 1]
    assert maps["has_label"][v, u].all()
    assert maps["has_label"][~sample.mask].all() and (maps["q"][~sample.mask] == 0).all()
    np.testing.assert_array_equal(maps["q"][v, u], sample.labels["q"])
    np.testing.assert_array_equal(maps["quaternion"][v, u], sample.labels["quaternion"])
    np.testing.assert_array_equal(maps["width"][v, u], sample.labels["width"])
    unlabelled = sample.mask.copy()
    unlabelled[v, u] = False
    assert not maps["has_label"][unlabelled].any()
    assert maps["quaternion"].shape == (*sample.mask.shape, 4)


def test_dense_targets_take_the_last_of_the_rows_that_share_a_pixel(tmp_path, objects):
    url = tmp_path / "t.zarr"
    write_all(url, objects[:1])
    sample = open_dataset(url)[1]
    rows = sample.labels
    assert len(rows["q"]) >= 5
    other = dict(rows, width=np.full_like(rows["width"], 0.123), q=1 - rows["q"])
    u, v = rows["uv"][:5, 0], rows["uv"][:5, 1]
    for first, last in ((rows, other), (other, rows)):  # five pixels with two rows each
        merged = {name: np.concatenate([first[name], last[name][:5]]) for name in rows}
        maps = dense_targets(dataclasses.replace(sample, labels=merged))
        np.testing.assert_array_equal(maps["width"][v, u], last["width"][:5])
        np.testing.assert_array_equal(maps["q"][v, u], last["q"][:5])
        np.testing.assert_array_equal(
            maps["width"][rows["uv"][5:, 1], rows["uv"][5:, 0]], first["width"][5:]
        )


def test_splits_are_by_object_seeded_and_cover_every_view(tmp_path, objects):
    url = tmp_path / "p.zarr"
    write_all(url, objects)
    ds = open_dataset(url)
    parts = ds.split(seed=3, fractions=(0.5, 0.5, 0.0))
    assert sorted(np.concatenate(list(parts.values())).tolist()) == list(range(len(ds)))
    owners = {name: {ds.locate(int(i))[0] for i in idx} for name, idx in parts.items()}
    assert not owners["train"] & owners["val"] and len(parts["test"]) == 0
    again = ds.split(seed=3, fractions=(0.5, 0.5, 0.0))
    assert all(np.array_equal(parts[k], again[k]) for k in parts)
    with pytest.raises(ValueError, match="fractions"):
        ds.split(seed=0, fractions=(0.5, 0.6, 0.0))


def test_jet_uses_the_spec_bounds():
    import cv2

    depth = np.array([[0.1, 0.4, 0.65, 1.4, 3.0]], dtype=np.float32)
    image = jet(depth)
    lut = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[None], cv2.COLORMAP_JET)[0]
    np.testing.assert_array_equal(image[0], lut[[0, 0, 64, 255, 255]])


def test_kinect_noise_is_seeded_and_quantised_like_the_model():
    depth = np.full((60, 80), 1.0, dtype=np.float32)
    a = kinect_noise(depth, np.random.default_rng(0))
    assert np.array_equal(a, kinect_noise(depth, np.random.default_rng(0)))
    assert not np.array_equal(a, kinect_noise(depth, np.random.default_rng(1)))
    measured = a[a > 0]
    assert measured.size > 0.7 * a.size
    # final depths sit on the model's bands 35130 / k / 100
    k = 35130.0 / (measured.astype(np.float64) * 100.0)
    np.testing.assert_allclose(k, np.round(k), atol=1e-3)
    assert abs(np.median(measured) - 1.0) < 0.01


def test_open_dataset_refuses_what_is_not_a_store(tmp_path):
    with pytest.raises(FileNotFoundError, match="not a gpnet-datagen store"):
        open_dataset(tmp_path / "nothing.zarr")
    assert "no run manifest" in str(validate_store(tmp_path / "nothing.zarr")[0])


def test_unsafe_object_ids_are_refused(tmp_path, objects):
    record, views = objects[0]
    store = create_store(tmp_path / "u.zarr", CONFIG, 0)
    bad = record.model_copy(update={"object_id": "../escape"})
    with pytest.raises(ValueError, match="safe"):
        write_object(store, bad, [])
    assert json.loads((tmp_path / "u.zarr" / "zarr.json").read_text())["node_type"] == "group"
    _ = open_store  # the URL helper is exercised by every test above


def test_chunk_reader_falls_back_to_zarr_for_other_codecs(tmp_path):
    import zarr
    from zarr.codecs import ZstdCodec
    from zarr.core.sync import sync

    from gpnet_datagen.storage.chunks import ChunkReader

    store = open_store(tmp_path / "other.zarr")
    data = np.arange(4 * 5 * 6, dtype=np.uint16).reshape(4, 5, 6)
    plain = zarr.create_array(
        store,
        name="plain",
        shape=data.shape,
        chunks=(1, 5, 6),
        dtype=data.dtype,
        compressors=[ZstdCodec()],
    )
    plain[...] = data
    reader = ChunkReader(store, plain)
    assert not reader.direct
    np.testing.assert_array_equal(sync(reader.chunk(2))[0], data[2])


def test_a_corrupt_chunk_fails_loudly_in_the_loader(tmp_path, objects):
    url = tmp_path / "c.zarr"
    write_all(url, objects[:1])
    shard = url / "scenes" / "001" / "images" / "c" / "0" / "0" / "0" / "0"
    data = bytearray(shard.read_bytes())
    data[100] ^= 0x01
    shard.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="checksum"):
        open_dataset(url)[0]
    shard.write_bytes(bytes(data[:10]))  # shorter than its own index
    with pytest.raises(ValueError, match="truncated"):
        open_dataset(url)[0]
    shard.unlink()
    with pytest.raises(FileNotFoundError, match="missing"):
        open_dataset(url)[0]


def test_dense_targets_refuse_rows_off_the_image(tmp_path, objects):
    """A transform that moves a row off the image gets an error naming the rows' range:
    numpy would wrap a negative index onto the image's far side and write a target there."""
    url = tmp_path / "o.zarr"
    write_all(url, objects[:1])
    sample = open_dataset(url)[1]
    h, w = sample.mask.shape
    for axis, value, named in (
        (0, -1, r"u in \[-1, "),
        (0, w, rf"u in \[\d+, {w}\]"),
        (1, h, rf"v in \[\d+, {h}\]"),
    ):
        uv = sample.labels["uv"].copy()
        uv[0, axis] = value
        moved = dataclasses.replace(sample, labels=dict(sample.labels, uv=uv))
        with pytest.raises(ValueError, match=rf"labels.uv: rows off the {w} x {h} image .*{named}"):
            dense_targets(moved)
    assert dense_targets(sample)["q"].shape == (h, w)  # the rows as stored are on the image


def test_label_rows_under_an_edited_shape_are_refused_not_misread(tmp_path, objects):
    """The loader decodes a view's rows from part of a chunk: a ``zarr.json`` edited to
    another column count must be refused naming the chunk, not read as shifted rows."""
    import json

    url = tmp_path / "e.zarr"
    write_all(url, objects[:1])
    meta = url / "scenes" / "001" / "label_floats" / "zarr.json"
    document = json.loads(meta.read_bytes())
    for shape in (
        document["shape"],
        document["chunk_grid"]["configuration"]["chunk_shape"],
        document["codecs"][0]["configuration"]["chunk_shape"],
    ):
        shape[1] += 1
    meta.write_text(json.dumps(document))
    with pytest.raises(ValueError, match="label_floats/c/0/0 does not decode"):
        open_dataset(url)[0]


def test_torch_adapter_with_a_multi_worker_loader(tmp_path, objects):
    torch = pytest.importorskip(
        "torch", reason="PyTorch is not installed (optional extra: gpnet-datagen[torch])"
    )
    from gpnet_datagen.storage.loaders.torch_adapter import torch_views

    url = tmp_path / "torch.zarr"
    write_all(url, objects)
    ds = open_dataset(url)
    split = ds.split(seed=0, fractions=(0.5, 0.5, 0.0))
    views = torch_views(url, indices=split["train"])
    loader = torch.utils.data.DataLoader(views, batch_size=2, num_workers=2)
    batches = list(loader)
    assert sum(len(b["depth"]) for b in batches) == len(split["train"])
    first = batches[0]
    assert first["depth"].shape == (2, 480, 640) and first["quaternion"].shape == (2, 480, 640, 4)
    np.testing.assert_array_equal(first["depth"][0].numpy(), ds[int(split["train"][0])].depth)


def test_a_damaged_commit_file_is_reported_not_skipped(tmp_path, objects):
    url = tmp_path / "dc.zarr"
    write_all(url, objects[:1])
    commit = url / "commits" / "001" / "zarr.json"
    commit.write_bytes(commit.read_bytes()[:-7])
    problems = validate_store(url)
    assert [p.group_id for p in problems] == ["001"] and "commit" in problems[0].message


def test_a_folder_that_is_not_a_store_is_never_cleared(tmp_path):
    folder = tmp_path / "user-data"
    folder.mkdir()
    (folder / "notes.txt").write_text("keep me")
    with pytest.raises(StoreError, match="not empty"):
        create_store(folder, CONFIG, 0)
    assert (folder / "notes.txt").read_text() == "keep me"


def test_an_object_of_empty_masks_reads_back(tmp_path, objects):
    record, views = objects[0]
    blank = [
        v.model_copy(
            update={
                "instance": np.zeros_like(v.instance),
                "labels": v.labels.model_copy(update={name: value[:0] for name, value in v.labels}),
            }
        )
        for v in views
    ]
    url = tmp_path / "blank.zarr"
    store = create_store(url, CONFIG, 0)
    write_object(store, record, blank)
    assert not open_dataset(url)[0].mask.any()
    assert validate_store(url) == []


def test_a_changed_record_attribute_is_found(tmp_path, objects):
    url = tmp_path / "attr.zarr"
    write_all(url, objects[:1])
    meta = url / "objects" / "001" / "zarr.json"
    data = json.loads(meta.read_text())
    data["attributes"]["record"]["scale"] *= 1.001  # still a valid record, but not the same
    meta.write_text(json.dumps(data))
    problems = validate_store(url)
    assert any(p.group_id == "001" and "record attributes" in p.message for p in problems)


def test_validate_rejects_a_row_whose_pixel_shows_another_depth(tmp_path, objects):
    """SPEC §7a: a row whose contact depth is 10 mm off (at least 7 mm off its pixel's depth,
    which lay within 3 mm of it) is reported."""
    record, views = objects[0]
    view = next(v for v in views if len(v.labels))
    shifted = view.labels.contact_depth.copy()
    shifted[0] += np.float32(0.010)
    labels = view.labels.model_copy(update={"contact_depth": shifted})
    bad = [view.model_copy(update={"labels": labels}) if v is view else v for v in views]
    url = tmp_path / "off.zarr"
    store = create_store(url, CONFIG, 0)
    write_object(store, record, bad)
    problems = validate_store(url)
    assert len(problems) == 1 and "1 label rows sit on a pixel" in problems[0].message
    assert problems[0].view == views.index(view)


@pytest.mark.parametrize(
    "column, change, message",
    [
        ("q", lambda c: 1 - c, "row q disagrees with the scene's grasp flags"),
        ("grasp_id", lambda c: c + 10_000, "a row names an object or grasp the scene does not"),
        ("epsilon", lambda c: c * np.float32(0.5), "row epsilon or width differs"),
    ],
)
def test_validate_checks_an_objects_rows_against_its_grasps_and_hinge(
    tmp_path, objects, column, change, message
):
    """A row written with another grasp's flags, a grasp the object does not hold, or
    another ε is reported for its view (the schema holds: only its scene and the object's
    grasp table tell)."""
    record, views = objects[0]
    view = next(v for v in views if len(v.labels) and v.labels.q.any())
    rows = view.labels
    edited = getattr(rows, column).copy()
    edited[0] = change(edited[0])
    update = {column: edited}
    if column == "q":  # keep q => collision-free, which the schema checks itself
        update["collision_free"] = np.where(np.arange(len(rows)) == 0, True, rows.collision_free)
    labels = rows.model_copy(update=update)
    bad = [view.model_copy(update={"labels": labels}) if v is view else v for v in views]
    url = tmp_path / "rows.zarr"
    write_object(create_store(url, CONFIG, 0), record, bad)
    problems = validate_store(url)
    assert [(p.view, message in p.message) for p in problems] == [(views.index(view), True)]


def test_label_rows_refuse_a_negative_grasp_id(objects):
    rows = next(v for v in objects[0][1] if len(v.labels)).labels
    data = {name: getattr(rows, name) for name in type(rows).model_fields}
    data["grasp_id"] = np.where(np.arange(len(rows)) == 0, -1, rows.grasp_id).astype(np.int32)
    with pytest.raises(ValueError, match="grasp_id"):
        type(rows)(**data)


def test_a_store_of_another_schema_is_refused(tmp_path):
    url = tmp_path / "old.zarr"
    create_store(url, CONFIG, 0)
    meta = url / "zarr.json"
    document = json.loads(meta.read_text())
    document["attributes"]["gpnet_datagen"]["schema_version"] = 1
    meta.write_text(json.dumps(document))
    with pytest.raises(StoreError, match="schema 1"):
        create_store(url, CONFIG, 0)


@pytest.mark.parametrize("old", [3, 4, 5])
def test_a_store_of_an_older_schema_is_refused_by_every_reader_naming_both_versions(
    tmp_path, objects, old
):
    """A 0.2 store (schema 3: views in the object's group, scenes' commits apart), one of
    schema 4 (every small array on its own: 93 keys an object) or of schema 5 (depth and
    instance arrays of their own, 15 keys an object, and its images' digests of their decoded
    bytes) is not read as if it were this layout: the loader, validate, info and a resumed
    run each name both schemas."""
    from gpnet_datagen.datagen.driver import check_output
    from gpnet_datagen.schemas.manifest import SCHEMA_VERSION

    url = tmp_path / f"v{old}.zarr"
    write_all(url, objects[:1])
    meta = url / "zarr.json"
    document = json.loads(meta.read_text())
    document["attributes"]["gpnet_datagen"]["schema_version"] = old
    meta.write_text(json.dumps(document))
    both = f"schema {old}.*{SCHEMA_VERSION}"
    with pytest.raises(StoreError, match=both):
        open_dataset(url)
    with pytest.raises(StoreError, match=both):
        check_output(str(url), resume=True)
    (problem,) = validate_store(url)
    assert re.search(both, problem.message) and "regenerate" in problem.message
    with pytest.raises(StoreError, match=both):  # info too: its commits would read as none
        store_info(str(url))


def test_zarr_reads_the_images_shard_laid_view_by_view(tmp_path, objects):
    """The images shard lays each view's two chunks (its depth steps, then its instance map)
    end to end, view after view, where zarr-python's own writer would lay a shard's chunks
    in Morton order; the shard's index locates every chunk, so plain zarr reads the array as
    the loader does, and a view's two chunks are one range read."""
    import zarr

    from gpnet_datagen.storage.chunks import ChunkReader
    from gpnet_datagen.storage.layout import DEPTH_CHANNEL, INSTANCE_CHANNEL

    url = tmp_path / "z.zarr"
    write_all(url, objects[:1])
    images = zarr.open_array(url, path="scenes/001/images", mode="r")
    assert images.chunks == (1, 1, *images.shape[2:]) and images.shards == images.shape
    stack = images[...]
    ds = open_dataset(url)
    for j in range(len(ds)):
        sample = ds[j]
        np.testing.assert_array_equal(stack[j, INSTANCE_CHANNEL], sample.instance)
        np.testing.assert_array_equal(
            stack[j, DEPTH_CHANNEL].astype(np.float32) * np.float32(DEPTH_UNIT), sample.depth
        )
    reader = ChunkReader(open_store(str(url)), images)
    index = np.frombuffer(
        (url / "scenes/001/images/c/0/0/0/0").read_bytes()[-16 * 2 * len(ds) - 4 : -4], "<u8"
    ).reshape(-1, 2)
    assert (index[1:, 0] == index[:-1, 0] + index[:-1, 1]).all()  # end to end, in order
    np.testing.assert_array_equal(reader.chunk_now(1)[0], stack[1])


@pytest.mark.parametrize(
    "array, chunks, shards",
    [
        (
            np.arange(7 * 48 * 64, dtype=np.uint16).reshape(7, 48, 64) % 977,
            (1, 48, 64),
            (7, 48, 64),
        ),
        (np.random.default_rng(0).random((5000, 12)).astype(np.float32), (4096, 12), (8192, 12)),
        (np.random.default_rng(1).random((40, 24)) > 0.5, (40, 24), None),
        (np.arange(30, dtype=np.int64).reshape(10, 3), (10, 3), None),
        (np.zeros((0, 4), np.int32), (4096, 4), (4096, 4)),
    ],
    ids=["a-chunk-an-item", "padded-rows", "bool", "int64", "empty"],
)
def test_the_writers_chunks_are_the_bytes_zarr_writes(tmp_path, array, chunks, shards):
    """Arrays are written without zarr's write path; every file, chunks and ``zarr.json``,
    must be the one zarr writes for the same array, codecs and chunking."""
    import zarr

    from gpnet_datagen.storage.chunks import array_blobs, array_metadata
    from gpnet_datagen.storage.layout import compressors

    z = zarr.create_array(
        tmp_path / "a.zarr",
        shape=array.shape,
        dtype=array.dtype,
        chunks=chunks,
        shards=shards,
        compressors=compressors(),
        fill_value=0,
        config={"write_empty_chunks": True},
    )
    z[...] = array
    ours = dict(array_blobs(array, chunks, shards))
    theirs = (
        {
            str(p.relative_to(tmp_path / "a.zarr")): p.read_bytes()
            for p in (tmp_path / "a.zarr" / "c").rglob("*")
            if p.is_file()
        }
        if (tmp_path / "a.zarr" / "c").exists()
        else {}
    )
    assert ours.keys() == theirs.keys()
    for key in ours:
        assert ours[key] == theirs[key], key
    metadata = array_metadata(array.shape, array.dtype, chunks, shards)
    assert metadata == (tmp_path / "a.zarr" / "zarr.json").read_bytes()


def test_array_metadata_is_the_document_zarr_writes_for_any_layout():
    """The writer fills shapes into a kept document text: for arrays of 0 to 4 axes, empty
    ones included, sharded or not, of several dtypes and under zarr's indent settings, its
    ``zarr.json`` must be zarr's own, byte for byte."""
    import zarr
    from zarr.core.buffer import default_buffer_prototype

    from gpnet_datagen.storage.chunks import array_metadata
    from gpnet_datagen.storage.layout import compressors
    from gpnet_datagen.storage.store import sync

    rng = np.random.default_rng(9)
    for indent in (2, 4, None):
        with zarr.config.set({"json_indent": indent}):
            for dtype in ("uint16", "float32", "int64", "bool"):
                for ndim in range(5):
                    for sharded in (False, True):
                        if sharded and ndim == 0:
                            continue
                        chunks = tuple(int(c) for c in rng.integers(1, 40, ndim))
                        shards = tuple(c * int(rng.integers(1, 4)) for c in chunks)
                        shape = tuple(int(n) for n in rng.integers(0, 120, ndim))
                        store = zarr.storage.MemoryStore()
                        zarr.create_array(
                            store,
                            shape=shape,
                            dtype=dtype,
                            chunks=chunks,
                            shards=shards if sharded else None,
                            compressors=compressors(),
                            fill_value=0,
                            config={"write_empty_chunks": True},
                        )
                        theirs = sync(store.get("zarr.json", default_buffer_prototype()))
                        ours = array_metadata(
                            shape, np.dtype(dtype), chunks, shards if sharded else None
                        )
                        assert ours == theirs.to_bytes(), (indent, dtype, shape, sharded)


def test_a_chunks_bytes_do_not_depend_on_blosc_threads(tmp_path):
    """A full-size image spans many blosc blocks, which blosc's own threads store in the order
    they finish: the writer's bytes must be the same with any thread count, run after run,
    and the ones zarr writes."""
    import zarr
    from numcodecs import blosc

    from gpnet_datagen.storage.chunks import encode_chunk
    from gpnet_datagen.storage.layout import compressors

    rng = np.random.default_rng(3)
    ramp = np.add.outer(np.arange(480), np.arange(640)) * 7
    image = (ramp + rng.integers(0, 40, (480, 640))).astype(np.uint16)
    z = zarr.create_array(
        tmp_path / "a.zarr",
        shape=image.shape,
        dtype=image.dtype,
        chunks=image.shape,
        compressors=compressors(),
        fill_value=0,
        config={"write_empty_chunks": True},
    )
    z[...] = image
    theirs = (tmp_path / "a.zarr" / "c" / "0" / "0").read_bytes()
    threads, before = blosc.get_nthreads(), blosc.use_threads
    try:
        blosc.use_threads = True
        for n in (1, 2, 4, 8):
            blosc.set_nthreads(n)
            for _ in range(5):
                assert encode_chunk(image) == theirs, n
        assert blosc.use_threads is True  # the caller's setting is left as it was
    finally:
        blosc.set_nthreads(threads)
        blosc.use_threads = before


def test_freed_view_arrays_are_reused_without_fresh_pages():
    """A loader's view makes about 10 MB of arrays (depth, mask, instance, steps, the dense
    maps) and drops them before the next view. Once :func:`keep_freed_memory` has tuned
    glibc's allocator (``open_dataset`` does it by default) the next view's arrays take the
    freed memory; untuned, in a fresh process, every view faults in thousands of pages.
    Where the C library is not glibc, the call must say so (False) and change nothing."""
    import platform
    import subprocess
    import sys

    script = """
import resource, sys
import numpy as np
from gpnet_datagen.storage.allocator import keep_freed_memory
tuned = keep_freed_memory() if sys.argv[1] == "1" else False
pixels = 480 * 640
sizes = [4 * pixels, pixels, 2 * pixels, 2 * pixels, 16 * pixels, 4 * pixels, 4 * pixels, pixels]
def view():  # every array of the view alive at once, then all dropped
    arrays = [np.ones(n, np.uint8) for n in sizes]
    return sum(int(a[-1]) for a in arrays)
for _ in range(5):
    view()
faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    view()
print(tuned, (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults) / 20)
"""

    def run(reuse: bool) -> tuple[bool, float]:
        done = subprocess.run(
            [sys.executable, "-c", script, "1" if reuse else "0"],
            capture_output=True,
            text=True,
            check=True,
        )
        tuned, faults = done.stdout.split()[-2:]
        return tuned == "True", float(faults)

    (_, fresh), (tuned, reused) = run(False), run(True)
    if sys.platform.startswith("linux") and platform.libc_ver()[0] == "glibc":
        assert tuned
        assert fresh > 200, fresh
        assert reused < 0.05 * fresh, (fresh, reused)
    else:
        assert not tuned


def test_a_byte_range_decodes_like_the_whole_chunk():
    """The loader decodes a view's rows from only the blosc blocks that hold them: any byte
    range must equal the same range of the whole chunk decoded by blosc, for compressible
    and incompressible blocks in one chunk, a whole chunk stored raw, a short last block and
    the images' uint16."""
    import struct

    from numcodecs import blosc

    from gpnet_datagen.storage.chunks import decode_range, encode_chunk

    rng = np.random.default_rng(0)
    noise = rng.integers(0, 2**31, (4096, 4)).astype(np.int32)
    mixed = np.concatenate([noise[:2048], np.zeros((2048, 4), np.int32)])
    cases = {
        "floats": rng.random((4096, 12)).astype(np.float32),
        "ints": rng.integers(0, 640, (4096, 4)).astype(np.int32),
        "short last block": rng.random((1000, 12)).astype(np.float32),
        "zeros": np.zeros((4096, 12), np.float32),
        "incompressible": noise,
        "raw and compressed blocks": mixed,
        "image": (rng.random((480, 640)) * 1000).astype(np.uint16),
    }
    for name, array in cases.items():
        data = encode_chunk(array)[:-4]
        whole = np.empty(array.shape, array.dtype)
        blosc.decompress(data, whole)
        raw = whole.tobytes()
        assert raw == array.tobytes()
        for start, stop in [(0, len(raw)), (0, 1), (len(raw) - 5, len(raw))] + [
            tuple(sorted(rng.integers(0, len(raw) + 1, 2))) for _ in range(200)
        ]:
            assert decode_range(data, int(start), int(stop)) == raw[start:stop], (name, start)
        kept: dict[int, bytes] = {}  # blocks kept from one range to the next, as the loader does
        for start in range(0, len(raw), len(raw) // 7 + 1):
            stop = min(start + len(raw) // 5, len(raw))
            assert decode_range(data, start, stop, kept) == raw[start:stop], (name, start)
    data = encode_chunk(mixed)[:-4]
    nbytes, blocksize, _ = struct.unpack_from("<III", data, 4)
    starts = struct.unpack_from(f"<{-(-nbytes // blocksize)}i", data, 16)
    streams = [struct.unpack_from("<i", data, at)[0] for at in starts]
    assert blocksize in streams and min(streams) < blocksize  # both kinds of block


def test_a_local_write_is_whole_or_absent_and_refused_read_only(tmp_path):
    """Local keys are written to a temporary file renamed over the key: a rewrite replaces
    the bytes whole and leaves no temporary file; a read-only store refuses to write."""
    from gpnet_datagen.storage.store import get_bytes, open_store, set_bytes, set_many

    store = open_store(tmp_path / "s.zarr")
    set_many(store, {"a/b/c": b"one", "a/zarr.json": b"{}"})
    set_bytes(store, "a/b/c", b"two")
    assert get_bytes(store, "a/b/c") == b"two" and get_bytes(store, "a/zarr.json") == b"{}"
    assert sorted(p.name for p in (tmp_path / "s.zarr").rglob("*") if p.is_file()) == [
        "c",
        "zarr.json",
    ]
    with pytest.raises(ValueError, match="read-only"):
        set_bytes(open_store(tmp_path / "s.zarr", read_only=True), "a/b/c", b"three")
    assert get_bytes(store, "a/b/c") == b"two"


def test_record_arrays_read_directly_are_zarrs_arrays(tmp_path, objects):
    """Every one-chunk array of a store read from its files is what zarr reads (dtype, shape,
    values): a group's packed small arrays are so, and sharded arrays and remote stores are
    left to zarr; a flipped byte is refused naming its chunk; a chunk never written reads as
    the fill value, as zarr's."""
    import zarr

    from gpnet_datagen.storage.chunks import whole_now

    url = tmp_path / "direct.zarr"
    store, _ = write_all(url, objects)
    direct = []
    for meta in sorted(url.rglob("zarr.json")):
        path = str(meta.parent.relative_to(url))
        node = zarr.open(store, path=path, mode="r") if path != "." else None
        if not isinstance(node, zarr.Array):
            continue
        read = whole_now(store, path)
        if read is None:
            assert node.shards is not None  # the image stacks and the row tables
            continue
        expected = np.asarray(node[...])
        assert read.dtype == expected.dtype and read.shape == expected.shape
        np.testing.assert_array_equal(read, expected)
        direct.append(path)
    assert {"objects/001/packed", "scenes/001/packed"} <= set(direct)
    memory = f"memory://direct-{uuid.uuid4().hex}"
    write_all(memory, objects[:1])
    assert whole_now(open_store(memory), "objects/001/packed") is None

    chunk = url / "objects" / "001" / "packed" / "c" / "0"
    data = bytearray(chunk.read_bytes())
    data[len(data) // 2] ^= 0x01
    chunk.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="checksum mismatch in objects/001/packed/c/0"):
        whole_now(store, "objects/001/packed")
    chunk.unlink()
    expected = np.asarray(zarr.open(store, path="objects/001/packed", mode="r")[...])
    np.testing.assert_array_equal(whole_now(store, "objects/001/packed"), expected)

    # metadata that no longer fits its chunk, or is not JSON, is refused naming the array
    meta = url / "scenes" / "001" / "packed" / "zarr.json"
    document = json.loads(meta.read_text())
    n = document["shape"][0]
    document["shape"] = document["chunk_grid"]["configuration"]["chunk_shape"] = [n + 7]
    meta.write_text(json.dumps(document))
    with pytest.raises(ValueError, match="scenes/001/packed/c/0 does not decode"):
        whole_now(store, "scenes/001/packed")
    meta.write_bytes(b"{not json")
    with pytest.raises(ValueError, match="scenes/001/packed/zarr.json is not valid JSON"):
        whole_now(store, "scenes/001/packed")


def test_plain_zarr_and_numpy_read_every_packed_array_as_the_record_holds_it(tmp_path, objects):
    """An object is 13 keys (its annotation's 3, its scene group's 9, its commit), whatever
    its views or poses; each packed member is its index's bytes of the group's ``packed``
    array, read with zarr and numpy only, and equals the record's array; a store read back
    gives the records written."""
    import zarr

    from gpnet_datagen.storage.records import object_record

    url = tmp_path / "plain.zarr"
    write_all(url, objects)
    for record, views in objects:
        oid = record.object_id
        keys = [p for f in ("objects", "scenes", "commits") for p in (url / f / oid).rglob("*")]
        assert len([p for p in keys if p.is_file()]) == 13
        group = zarr.open_group(str(url), path=f"objects/{oid}", mode="r")
        raw = np.asarray(group["packed"][...])
        assert raw.dtype == np.uint8 and raw.ndim == 1
        members = {}
        for name, entry in dict(group.attrs["packed"]).items():
            size = int(np.prod(entry["shape"])) * np.dtype(entry["dtype"]).itemsize
            assert entry["offset"] % 8 == 0
            piece = raw[entry["offset"] : entry["offset"] + size].view(entry["dtype"])
            members[name] = piece.reshape(entry["shape"])
        np.testing.assert_array_equal(members["mesh/vertices"], record.vertices)
        np.testing.assert_array_equal(members["hinge/free"], record.hinge.free)
        np.testing.assert_array_equal(members["grasps/epsilon"], record.grasps.epsilon)
        assert members["hinge/region_counts"].dtype == record.hinge.region_counts.dtype
        back = object_record(group)
        np.testing.assert_array_equal(back.collision.offsets, record.collision.offsets)
        scenes = zarr.open_group(str(url), path=f"scenes/{oid}", mode="r")
        index = dict(scenes.attrs["packed"])
        raw = np.asarray(scenes["packed"][...])
        entry = index["views/T_world_camera"]
        poses = raw[entry["offset"] : entry["offset"] + 128 * len(views)].view("<f8")
        np.testing.assert_array_equal(
            poses.reshape(entry["shape"]), np.stack([v.T_world_camera for v in views])
        )
        assert scenes["images"].shape == (len(views), 2, *views[0].depth.shape)
        assert "views" not in scenes and "depth" not in scenes and "instance" not in scenes


def test_validate_catches_a_flipped_byte_inside_a_packed_array(tmp_path, objects):
    """A byte flipped in an object's or a scene group's packed array is a problem of that
    object, naming the packed array; the rest of the store is still sound."""
    url = tmp_path / "flip.zarr"
    write_all(url, objects)
    assert validate_store(url) == []
    for kind, oid in (("objects", "001"), ("scenes", "003")):
        chunk = url / kind / oid / "packed" / "c" / "0"
        data = bytearray(chunk.read_bytes())
        data[len(data) // 3] ^= 0x10
        chunk.write_bytes(bytes(data))
    problems = validate_store(url)
    assert {p.group_id for p in problems} == {"001", "003"}
    packed = [p for p in problems if p.message.startswith("objects/001/packed: cannot be read")]
    assert len(packed) == 1 and "checksum mismatch" in packed[0].message  # once, not per member
    assert [p.group_id for p in packed] == ["001"]
    assert any(p.group_id == "003" and "scenes/003/packed" in p.message for p in problems)


def test_a_samples_camera_is_its_own_and_a_dataset_pickles(tmp_path, objects):
    """Writing to a sample's intrinsics (a transform that scales them in place) changes no
    other read of the view; a dataset pickles (a spawned worker of the user's own loader) and
    reads the same views after; ``cached_groups`` bounds the groups kept open."""
    url = tmp_path / "c.zarr"
    write_all(url, objects)
    ds = open_dataset(url, cached_groups=1)
    first = ds[0]
    fx = float(first.intrinsics[0, 0])
    first.intrinsics[:2] *= 0.5
    first.T_world_camera[:3, 3] += 1.0
    again = ds[0]
    assert again.intrinsics[0, 0] == fx and not np.shares_memory(again.intrinsics, first.intrinsics)
    np.testing.assert_array_equal(ds.stored_view(0)[3], again.T_world_camera)
    last = len(ds) - 1
    copy = pickle.loads(pickle.dumps(ds))
    assert copy.cached_groups == 1 and len(copy) == len(ds)
    for i in (0, last, 0):  # two groups through a cache of one
        np.testing.assert_array_equal(copy[i].depth, ds[i].depth)
        assert copy[i].labels.keys() == ds[i].labels.keys()
    assert copy._handle.cache_info().currsize == 1
    with pytest.raises(ValueError, match="cached_groups"):
        open_dataset(url, cached_groups=0)


def test_dense_targets_take_a_mask_of_numbers_as_its_nonzero_pixels(tmp_path, objects):
    """A transform's mask resized as uint8 (0 / 1 or 0 / 255) gives the maps of the bool mask:
    ``~`` on numbers flips bits and would mark every pixel as labelled."""
    url = tmp_path / "m.zarr"
    write_all(url, objects[:1])
    sample = open_dataset(url)[1]
    expected = dense_targets(sample)
    for scale in (1, 255):
        numbers = dataclasses.replace(sample, mask=sample.mask.astype(np.uint8) * scale)
        maps = dense_targets(numbers)
        assert maps["has_label"].dtype == bool
        for name, value in expected.items():
            np.testing.assert_array_equal(maps[name], value)


def test_torch_views_take_a_transform_that_flips_the_image(tmp_path, objects):
    """A flip gives arrays of negative strides, which torch.from_numpy refuses: the item is
    made of contiguous copies, the flipped view's own values."""
    torch = pytest.importorskip(
        "torch", reason="PyTorch is not installed (optional extra: gpnet-datagen[torch])"
    )
    from gpnet_datagen.storage.loaders.torch_adapter import torch_views

    def flip(sample):
        uv = sample.labels["uv"].copy()
        uv[:, 0] = sample.depth.shape[1] - 1 - uv[:, 0]
        return dataclasses.replace(
            sample,
            depth=sample.depth[:, ::-1],
            mask=sample.mask[:, ::-1],
            instance=sample.instance[:, ::-1],
            labels=dict(sample.labels, uv=uv),
        )

    url = tmp_path / "f.zarr"
    write_all(url, objects[:1])
    sample = open_dataset(url)[1]
    item = torch_views(url, [1], flip)[0]
    np.testing.assert_array_equal(item["depth"].numpy(), sample.depth[:, ::-1])
    np.testing.assert_array_equal(item["mask"].numpy(), sample.mask[:, ::-1])
    expected = dense_targets(flip(sample))
    for name, value in expected.items():
        np.testing.assert_array_equal(item[name].numpy(), value)
    assert isinstance(item["depth"], torch.Tensor)


def test_torch_paths_refuse_indices_past_the_store_when_made(tmp_path, objects):
    """An index past the store is said when the dataset is made, not later in a worker."""
    pytest.importorskip(
        "torch", reason="PyTorch is not installed (optional extra: gpnet-datagen[torch])"
    )
    from gpnet_datagen.storage.loaders.torch_adapter import torch_loader, torch_views

    url = tmp_path / "i.zarr"
    write_all(url, objects[:1])
    views = len(open_dataset(url))
    for make in (torch_views, torch_loader):
        with pytest.raises(IndexError, match=f"store of {views} views"):
            make(url, [0, views])
        with pytest.raises(IndexError, match=f"store of {views} views"):
            make(url, [-views - 1])
        assert len(make(url, [0, -1, views - 1])) == 3


def test_a_reader_during_a_write_sees_only_committed_tasks_and_new_ones_once_reopened(url, objects):
    """A training job may read a store while a run still writes it: at every array of a
    task's write, a reader opened then holds exactly the committed tasks, reads each of their
    views, and never fails on the half-written one; re-opening it (not refreshing: a Dataset
    is the store as it was when opened) shows the new commit."""
    (first, first_views), (second, second_views) = objects
    store = create_store(url, CONFIG, 0)
    write_object(store, first, first_views)
    before = open_dataset(url)
    seen: list[tuple[int, list[str]]] = []

    def read_now(name: str) -> None:
        ds = open_dataset(url)  # opened while the second object is half-written
        for i in range(len(ds)):
            assert ds[i].object_id == first.object_id
            ds.dense_targets(i)
        seen.append((len(ds), [c.id for c in ds.objects]))
        if len(seen) % 8 == 1:  # the half-written task is not a problem either
            assert validate_store(url) == []

    write_object(store, second, second_views, on_array=read_now)
    assert len(seen) > 20  # every array of both groups
    assert set(map(tuple, (ids for _, ids in seen))) == {(first.object_id,)}
    assert {n for n, _ in seen} == {len(first_views)}
    assert len(before) == len(first_views)  # a dataset opened earlier keeps what it saw
    after = open_dataset(url)
    assert [c.id for c in after.objects] == sorted([first.object_id, second.object_id])
    assert len(after) == len(first_views) + len(second_views)
    undisturbed = f"memory://undisturbed-{uuid.uuid4().hex}"
    write_all(undisturbed, objects)
    assert data_digest(url) == data_digest(undisturbed)  # the readers changed nothing
