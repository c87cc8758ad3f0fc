"""The bench's floor of validate + write is "compression alone plus the write of its bytes"
(SPEC §11) of everything the phase stores: the same chunks compressed with the store's codec,
and as many files of the same sizes as the store got for the object (no timing asserted)."""

import os
import struct
from pathlib import Path

import google_crc32c
import numpy as np
import pytest
from numcodecs import blosc

from conftest import catalogue_urdf, small_config
from gpnet_datagen.datagen.bench.bench_pipeline import Floors, views_and_write
from gpnet_datagen.render.depth import RayCastRenderer
from gpnet_datagen.storage.layout import BLOSC_CLEVEL, commit_prefix, object_path, scene_path
from gpnet_datagen.storage.store import open_store
from gpnet_datagen.storage.writer import create_store
from gpnet_datagen.workers.annotate import annotate_object


def object_files(root: Path, object_id: str) -> dict[str, int]:
    """Every file of an object's output in the store at ``root`` and its size in bytes."""
    out = {}
    for prefix in (object_path(object_id), scene_path(object_id), commit_prefix(object_id)):
        for folder, _, names in os.walk(root / prefix):
            for name in names:
                path = Path(folder, name)
                out[path.relative_to(root).as_posix()] = path.stat().st_size
    return out


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> tuple[Floors, Path, str, int]:
    """A catalogue object's views encoded and written by the bench's measurement, with its
    floors: (floors, store folder, object id, views)."""
    config = small_config()
    record = annotate_object(catalogue_urdf(0), config.annotation, 0, object_id="000")
    folder = tmp_path_factory.mktemp("floors")
    url = folder / "store.zarr"
    store = create_store(url, config, 0)
    floor = Floors(folder)
    _, views = views_and_write(record, config, 0, store, RayCastRenderer(), floor)
    return floor, url, record.object_id, views


def test_store_floor_writes_as_many_files_of_the_same_sizes_as_the_store(written):
    floor, url, oid, views = written
    stored = object_files(url, oid)
    made = {p.name: p.stat().st_size for p in floor.store_folder.iterdir()}
    # the annotation group, the scene group (images, label rows, packed tables) and the commit
    assert {key.split("/")[0] for key in stored} == {"objects", "scenes", "commits"}
    assert views == floor.views > 0
    assert len(made) == len(stored) == floor.sizes["floor_files"] == floor.sizes["store_files"]
    assert sorted(made.values()) == sorted(stored.values())
    total = sum(stored.values())
    assert floor.sizes["floor_bytes"] == floor.sizes["store_bytes"] == total


def test_store_floor_compresses_the_same_bytes_into_the_stored_chunks(written):
    """Every chunk the floor compresses (the images' in the view loop, the rest from the
    store's decoded bytes) is byte for byte the chunk the store holds, CRC32C aside."""
    floor, _, _, views = written
    assert floor.differing_chunks == 0
    # one images array, a chunk a view's depth steps and one its instance map
    assert [len(chunks) for chunks in floor._images.values()] == [2 * views]
    store_floor, image_floor = floor.store_ms_per_view(), floor.ms_per_view()
    assert set(image_floor) == {"render", "compress", "write"}
    assert store_floor["compress_images"] == image_floor["compress"]
    assert store_floor["compress_rest"] > 0 and store_floor["write"] > 0
    assert store_floor["compress"] == pytest.approx(
        store_floor["compress_images"] + store_floor["compress_rest"]
    )


def test_a_chunk_compressed_otherwise_is_counted_as_differing(written, tmp_path):
    """The comparison can fail: a store whose packed chunk holds the same bytes compressed
    at another level differs from what the floor makes of them (the store's own level)."""
    floor, url, oid, _ = written
    copy = Floors(tmp_path)
    copy._images = floor._images
    key = url / object_path(oid) / "packed" / "c" / "0"
    original = key.read_bytes()
    raw = np.empty(struct.unpack_from("<I", original, 4)[0], np.uint8)
    blosc.decompress(original[:-4], raw)
    other = blosc.compress(raw, b"zstd", BLOSC_CLEVEL + 5, blosc.SHUFFLE, blosc.AUTOBLOCKS, 1)
    assert other != original[:-4]
    try:
        key.write_bytes(other + np.uint32(google_crc32c.value(other)).tobytes())
        copy.measure_store(open_store(url), oid)
    finally:
        key.write_bytes(original)
    assert copy.differing_chunks == 1
    assert copy.sizes["floor_files"] == copy.sizes["store_files"]
