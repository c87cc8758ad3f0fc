"""Direct writes and reads of the chunks of the arrays this package writes.

zarr-python's generic paths cost about 1.5 ms per sharded read and several ms per array
written; a training loader needs a view in well under that, and a worker writes hundreds of
views a second. The writer's arrays use one fixed codec chain (per chunk: little-endian bytes,
blosc zstd level 1 with byte shuffle, crc32c; sharded arrays hold their chunks in order and
an index of (offset, size) pairs, bytes then crc32c, at the end), so a chunk is encoded or
decoded here directly, following the zarr v3 specification, into the very bytes zarr writes
(the tests compare them). Arrays with any other chain are read through zarr instead.
"""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Iterator
from functools import lru_cache
from itertools import product
from pathlib import Path
from typing import Any

import google_crc32c
import numpy as np
import zarr
from numcodecs import blosc, zstd
from zarr.abc.store import RangeByteRequest, Store, SuffixByteRequest
from zarr.core.buffer import default_buffer_prototype
from zarr.storage import LocalStore

from gpnet_datagen.storage.layout import BLOSC_CLEVEL, BLOSC_CNAME, compressors

_EMPTY = np.uint64(2**64 - 1)
_EXPECTED_INNER = ["bytes", "blosc", "crc32c"]
_EXPECTED_INDEX = ["bytes", "crc32c"]


class ChunkReader:
    """Reads item ``k`` along the first axis of a sharded array: its chunk, or where the chunk
    grid also splits axis 1 (the images: a view's depth steps and instance map, a chunk each),
    its chunks along axis 1, which the writer lays end to end (one range read)."""

    def __init__(self, store: Store, array: zarr.Array) -> None:
        self.store = store
        self.array = array
        metadata: Any = array.metadata.to_dict()
        codecs = metadata["codecs"]
        config = codecs[0].get("configuration", {}) if len(codecs) == 1 else {}
        index = [c["name"] for c in config.get("index_codecs", [])]
        self.direct = (
            codecs[0]["name"] == "sharding_indexed"
            and _plain_chain(config.get("codecs", []), np.dtype(array.dtype))
            and index == _EXPECTED_INDEX
            and config.get("index_location", "end") == "end"
            and metadata["chunk_key_encoding"]["configuration"]["separator"] == "/"
        )
        self.chunk_shape = tuple(config.get("chunk_shape", array.chunks))
        self.shard_shape = tuple(array.shards or array.chunks)
        self.per_shard = tuple(
            s // c for s, c in zip(self.shard_shape, self.chunk_shape, strict=True)
        )
        self._per_shard_total = int(np.prod(self.per_shard))  # chunks a shard holds
        self._per_row = int(np.prod(self.per_shard[1:]))  # chunks a step along axis 0 spans
        # a step along axis 0 (an item: a view) as it is read: every chunk of the shard's
        # other axes, which may be split along axis 1 only (the images: a chunk a channel)
        self.item_shape = (self.chunk_shape[0], *self.shard_shape[1:])
        self.direct = self.direct and (
            self._per_row == 1
            or self.chunk_shape[0] == 1
            and all(c == s for c, s in zip(self.chunk_shape[2:], self.shard_shape[2:], strict=True))
        )
        self.dtype = np.dtype(array.dtype).newbyteorder("<")
        self._index: dict[tuple[int, ...], np.ndarray] = {}
        # a local store's files are read here directly, without zarr's event loop
        root = getattr(store, "root", None)
        self._folder = Path(root) if isinstance(store, LocalStore) and root else None
        self._files: dict[str, str] = {}  # shard key: its file's path (joined once)
        self._blocks: tuple[int, dict[int, bytes]] = (-1, {})  # chunk, its decoded blocks

    @property
    def local(self) -> bool:
        """Whether :meth:`chunk_now` can read without zarr (a direct chain, local files)."""
        return self.direct and self._folder is not None

    def chunk_now(self, k: int) -> np.ndarray:
        """:meth:`chunk` read synchronously from local files (only where :attr:`local`)."""
        if self._per_row > 1:
            return self._item(self.stored_item_now(k), self._located(k)[2])
        data = self.stored_now(k)
        if data is None:
            return np.full(self.chunk_shape, self.array.fill_value, dtype=self.dtype)
        return _decoded(data, np.empty(self.chunk_shape, dtype=self.dtype), self._located(k)[2])

    def _item(self, parts: list[bytes | None], key: str) -> np.ndarray:
        """Item ``k``'s array of :attr:`item_shape` from its chunks' compressed bytes (None:
        a chunk never written, the fill value), each decoded into its place along axis 1."""
        out = np.empty(self.item_shape, dtype=self.dtype)
        step = self.chunk_shape[1]
        for c, data in enumerate(parts):
            into = out[:, c * step : (c + 1) * step]
            if data is None:
                into[...] = self.array.fill_value
            else:  # contiguous: the grid splits axis 1 only, an item is one along axis 0
                _decoded(data, into, key)
        return out

    def stored_item_now(self, k: int) -> list[bytes | None]:
        """The compressed bytes (CRC32C checked and cut off; None where never written) of
        every chunk of item ``k`` from local files: one read where they lie end to end in
        the shard, as the writer lays them."""
        shard, within, key = self._located(k)
        fd = self._open(key)
        try:
            entries = self._index_now(fd, shard, key)[
                within * self._per_row : (within + 1) * self._per_row
            ].tolist()
            written = [(o, n) for o, n in entries if o != int(_EMPTY)]
            if not written:
                return [None] * len(entries)
            start = min(o for o, _ in written)
            end = max(o + n for o, n in written)
            data = os.pread(fd, end - start, start)
        finally:
            os.close(fd)
        if len(data) != end - start:
            raise ValueError(f"{key} is truncated: the stored bytes are corrupt")
        return [
            None if o == int(_EMPTY) else _checked(data[o - start : o - start + n], key)
            for o, n in entries
        ]

    def _open(self, key: str) -> int:
        try:
            return os.open(self._file(key), os.O_RDONLY)
        except FileNotFoundError:
            raise FileNotFoundError(f"shard {key} is missing") from None

    def _index_now(self, fd: int, shard: tuple[int, ...], key: str) -> np.ndarray:
        """The (offset, size) pairs of a shard's chunks, read from its open file once."""
        if shard not in self._index:
            n = self._per_shard_total
            size = os.fstat(fd).st_size
            if size < 16 * n + 4:
                raise ValueError(f"{key} is truncated: the stored bytes are corrupt")
            index = _checked(os.pread(fd, 16 * n + 4, size - 16 * n - 4), key)
            self._index[shard] = np.frombuffer(index, "<u8").reshape(n, 2)
        return self._index[shard]

    def items_now(self, k: int, start: int, stop: int) -> np.ndarray:
        """Items ``start:stop`` along axis 0 of chunk ``k``, read as :meth:`chunk_now` reads,
        decoding only the blosc blocks that hold them (a view's rows are a few kB of a
        4096-row chunk). A fresh array of its own."""
        data = self.stored_now(k)
        shape = (stop - start, *self.chunk_shape[1:])
        if data is None:
            return np.full(shape, self.array.fill_value, dtype=self.dtype)
        item = int(np.prod(self.chunk_shape[1:], dtype=np.int64)) * self.dtype.itemsize
        _sized(data, self.chunk_shape[0] * item, self._located(k)[2])
        if self._blocks[0] != k:  # consecutive views share blocks: the last ones are kept
            self._blocks = (k, {})
        kept = self._blocks[1]
        raw = decode_range(data, start * item, stop * item, kept)
        for b in sorted(kept)[:-2]:
            del kept[b]
        out = np.empty(shape, dtype=self.dtype)
        out.reshape(-1).view(np.uint8)[:] = np.frombuffer(raw, np.uint8)
        return out

    def stored_now(self, k: int) -> bytes | None:
        """The compressed bytes of chunk ``k`` from local files, their CRC32C checked and cut
        off; None where the chunk is empty (never written: the fill value). An array of one
        chunk an item only (:meth:`stored_item_now` reads the others)."""
        assert self._per_row == 1, "an item of several chunks: stored_item_now"
        shard, within, key = self._located(k)
        fd = self._open(key)
        try:
            offset, nbytes = self._index_now(fd, shard, key)[within * self._per_row].tolist()
            if offset == int(_EMPTY):
                return None
            data = os.pread(fd, nbytes, offset)
        finally:
            os.close(fd)
        if len(data) != nbytes:
            raise ValueError(f"{key} is truncated: the stored bytes are corrupt")
        return _checked(data, key)

    async def chunk(self, k: int) -> np.ndarray:
        """Chunk ``k`` along axis 0 (all of its other axes), as an array of chunk shape."""
        if not self.direct:
            lo = k * self.chunk_shape[0]
            return np.asarray(
                await self.array.async_array.getitem(slice(lo, lo + self.chunk_shape[0]))
            )
        shard, within, key = self._located(k)
        index = await self._shard_index(shard, key)
        entries = index[within * self._per_row : (within + 1) * self._per_row].tolist()
        written = [(o, n) for o, n in entries if o != int(_EMPTY)]
        if not written:
            if self._per_row > 1:
                return self._item([None] * len(entries), key)
            return np.full(self.chunk_shape, self.array.fill_value, dtype=self.dtype)
        start, end = min(o for o, _ in written), max(o + n for o, n in written)
        raw = await self.store.get(key, default_buffer_prototype(), RangeByteRequest(start, end))
        if raw is None:
            raise FileNotFoundError(f"shard {key} is missing")
        data = raw.to_bytes()
        if len(data) != end - start:
            raise ValueError(f"{key} is truncated: the stored bytes are corrupt")
        parts = [
            None if o == int(_EMPTY) else _checked(data[o - start : o - start + n], key)
            for o, n in entries
        ]
        if self._per_row > 1:  # one range read for the item's chunks, end to end
            return self._item(parts, key)
        assert parts[0] is not None
        return _decoded(parts[0], np.empty(self.chunk_shape, dtype=self.dtype), key)

    def _located(self, k: int) -> tuple[tuple[int, ...], int, str]:
        """Chunk ``k``'s shard, its place along axis 0 in the shard, and the shard's key."""
        shard = (k // self.per_shard[0],) + (0,) * (len(self.shard_shape) - 1)
        return shard, k % self.per_shard[0], self._shard_key(shard)

    def _file(self, key: str) -> str:
        if key not in self._files:
            self._files[key] = str(Path(self._folder or "", key))
        return self._files[key]

    def _shard_key(self, shard: tuple[int, ...]) -> str:
        return f"{self.array.path}/c/" + "/".join(str(i) for i in shard)

    async def _shard_index(self, shard: tuple[int, ...], key: str) -> np.ndarray:
        if shard not in self._index:
            n = int(np.prod(self.per_shard))
            raw = await self.store.get(
                key, default_buffer_prototype(), SuffixByteRequest(16 * n + 4)
            )
            if raw is None:
                raise FileNotFoundError(f"shard {key} is missing")
            self._index[shard] = np.frombuffer(_checked(raw.to_bytes(), key), "<u8").reshape(n, 2)
        return self._index[shard]


def whole_now(store: Store, path: str) -> np.ndarray | None:
    """The whole array at ``path`` of a local store, read from its files directly where it
    is one unsharded chunk of this package's chain (as every array of an object's or a
    scene's own record is): its ``zarr.json``, then its one chunk, CRC32C checked; None
    where it is not such an array (the caller reads it through zarr)."""
    root = getattr(store, "root", None)
    if not isinstance(store, LocalStore) or not root:
        return None
    folder = Path(root, path)
    try:
        metadata = json.loads((folder / "zarr.json").read_bytes())
    except FileNotFoundError:
        return None
    except ValueError as err:  # not JSON, or not UTF-8
        raise ValueError(
            f"{path}/zarr.json is not valid JSON: the stored bytes are corrupt"
        ) from err
    if not isinstance(metadata, dict) or metadata.get("data_type") not in _DIRECT_DTYPES:
        return None
    dtype = np.dtype(metadata["data_type"]).newbyteorder("<")
    shape = tuple(metadata.get("shape", ()))
    chunk = tuple(metadata.get("chunk_grid", {}).get("configuration", {}).get("chunk_shape", ()))
    separator = metadata.get("chunk_key_encoding", {}).get("configuration", {}).get("separator")
    fill = metadata.get("fill_value")
    if (
        metadata.get("node_type") != "array"
        or not _plain_chain(metadata.get("codecs", []), dtype)
        or separator != "/"
        or len(chunk) != len(shape)
        or any(c < n for c, n in zip(chunk, shape, strict=True))  # more than one chunk
        or not isinstance(fill, int | float)
    ):
        return None
    key = "c/" + "/".join("0" * len(shape)) if shape else "c"
    try:
        data = (folder / key).read_bytes()
    except FileNotFoundError:
        return np.full(shape, fill, dtype=dtype)
    out = _decoded(_checked(data, f"{path}/{key}"), np.empty(chunk, dtype=dtype), f"{path}/{key}")
    return out[tuple(slice(0, n) for n in shape)]


def _plain_chain(codecs: list[dict[str, Any]], dtype: np.dtype) -> bool:
    """Whether ``codecs`` are this package's chain for a chunk of ``dtype``: bytes
    (little-endian; a one-byte type has no byte order), blosc, crc32c."""
    if [c.get("name") for c in codecs] != _EXPECTED_INNER:
        return False
    endian = codecs[0].get("configuration", {}).get("endian")
    return endian == "little" or (endian is None and dtype.itemsize == 1)


def _decoded(data: bytes, out: np.ndarray, key: str) -> np.ndarray:
    """``out`` filled by the blosc buffer ``data`` (CRC32C already checked), which must
    decode to exactly its size: blosc fills a larger buffer in part and says nothing."""
    _sized(data, out.nbytes, key)
    blosc.decompress(data, out)
    return out


def _sized(data: bytes, nbytes: int, key: str) -> None:
    """Raise ``ValueError`` naming ``key`` unless the blosc buffer ``data`` decodes to
    ``nbytes``, the size its array's metadata gives a chunk (an edited shape would read
    other bytes as its items)."""
    if len(data) < 16 or struct.unpack_from("<I", data, 4)[0] != nbytes:
        raise ValueError(
            f"{key} does not decode to its array's {nbytes} bytes: the stored bytes or "
            f"their metadata are corrupt"
        )


_DIRECT_DTYPES = {
    "bool", "int8", "int16", "int32", "int64", "uint8", "uint16", "uint32", "uint64",
    "float32", "float64",
}  # fmt: skip


def _checked(data: bytes, key: str) -> bytes:
    body, stored = data[:-4], data[-4:]
    if np.uint32(google_crc32c.value(body)).tobytes() != stored:
        raise ValueError(f"checksum mismatch in {key}: the stored bytes are corrupt")
    return body


def rows_now(readers: tuple[ChunkReader, ...], a: int, b: int, chunk: int) -> list[Any]:
    """:func:`rows` read synchronously (every reader :attr:`ChunkReader.local`), decoding
    only the blosc blocks that hold the rows."""
    spans = [(k, max(a - k * chunk, 0), min(b - k * chunk, chunk)) for k in row_chunks(a, b, chunk)]
    out = []
    for reader in readers:
        parts = [reader.items_now(k, lo, hi) for k, lo, hi in spans]
        if not parts:
            out.append(np.zeros((0, *reader.chunk_shape[1:]), reader.dtype))
        else:
            out.append(np.concatenate(parts) if len(parts) > 1 else parts[0])
    return out


async def rows(readers: tuple[ChunkReader, ...], a: int, b: int, chunk: int) -> list[Any]:
    """Rows ``a:b`` of row-chunked arrays (every reader's chunks hold ``chunk`` rows)."""
    spans = row_chunks(a, b, chunk)
    parts = [[await r.chunk(k) for k in spans] for r in readers]
    return [_cut(r, p, a, b, chunk) for r, p in zip(readers, parts, strict=True)]


def row_chunks(a: int, b: int, chunk: int) -> range:
    """The chunks (of ``chunk`` rows) that hold rows ``a:b``."""
    return range(a // chunk, (b - 1) // chunk + 1) if b > a else range(0)


def _cut(reader: ChunkReader, parts: list[np.ndarray], a: int, b: int, chunk: int) -> np.ndarray:
    """Rows ``a:b`` of the consecutive chunks ``parts``."""
    if not parts:
        return np.zeros((0, *reader.chunk_shape[1:]), reader.dtype)
    block = np.concatenate(parts) if len(parts) > 1 else parts[0]
    start = a - (a // chunk) * chunk
    return block[start : start + b - a]


def decode_range(
    data: bytes, start: int, stop: int, decoded: dict[int, bytes] | None = None
) -> bytes:
    """Bytes ``start:stop`` of what the blosc buffer ``data`` decodes to, decoding only the
    blocks that hold them where the buffer is the store's kind (blosc 1 format: zstd, byte
    shuffle, one stream a block), and unshuffling only the items wanted; any other buffer is
    decoded whole. ``decoded`` (block index: its bytes as zstd gives them, still shuffled),
    where given, serves the blocks it holds and takes those decoded here.

    The buffer is a 16-byte header (the format version at byte 0, flags at 2, the shuffled
    item size at 3, then the decoded size, the block size and the buffer size, uint32), the
    start of each block (int32), then per block its stream: its size (int32) and a zstd
    frame, or the block's shuffled bytes as they are where the frame would be no smaller.
    """
    flags, typesize = data[2], data[3]
    nbytes, blocksize, _ = struct.unpack_from("<III", data, 4)
    stop = min(stop, nbytes)
    if start >= stop:
        return b""
    if flags & _MEMCPYED:
        return bytes(data[16 + start : 16 + stop])
    ours = (
        data[0] == _FORMAT and flags & (_BITSHUFFLE | _DONT_SPLIT | _CODEC) == _DONT_SPLIT | _ZSTD
    )
    if not ours or blocksize % typesize or nbytes % typesize:
        whole = np.empty(nbytes, np.uint8)
        blosc.decompress(data, whole)
        return whole[start:stop].tobytes()
    first, last = start // blocksize, (stop - 1) // blocksize
    starts = struct.unpack_from(f"<{last - first + 1}i", data, 16 + 4 * first)
    shuffled = bool(flags & _SHUFFLE) and typesize > 1
    pieces = []
    for b, at in zip(range(first, last + 1), starts, strict=True):
        size = min(blocksize, nbytes - b * blocksize)
        if decoded is not None and b in decoded:
            raw = decoded[b]
        else:
            (stream,) = struct.unpack_from("<i", data, at)
            raw = data[at + 4 : at + 4 + stream]
            if stream != size:
                raw = zstd.decompress(raw)
            if decoded is not None:
                decoded[b] = raw
        lo, hi = max(start - b * blocksize, 0), min(stop - b * blocksize, size)
        if shuffled:  # byte j of item i sits at j * items + i: gather the items wanted only
            items, i0, i1 = size // typesize, lo // typesize, -(-hi // typesize)
            wanted = np.frombuffer(raw, np.uint8).reshape(typesize, items)[:, i0:i1]
            pieces.append(wanted.T.tobytes()[lo - i0 * typesize : hi - i0 * typesize])
        else:
            pieces.append(raw[lo:hi])
    return b"".join(pieces)


_SHUFFLE, _MEMCPYED, _BITSHUFFLE, _DONT_SPLIT = 0x1, 0x2, 0x4, 0x10  # blosc 1 header flags
_CODEC, _ZSTD = 0xE0, 4 << 5  # the compressor's code, in the top three bits
_FORMAT = 2  # the buffer format version of blosc 1


def compress(data: np.ndarray) -> bytes:
    """``data`` (contiguous) blosc-compressed with the store's settings
    (:mod:`storage.layout`), its items of ``data.dtype.itemsize`` bytes shuffled.

    Always in this one thread: blosc's own threads put the blocks of a buffer in the order
    they finish and their number follows the machine's cores, so the same chunk would get
    other bytes from run to run and from machine to machine. One thread writes them in order,
    as zarr does (it compresses in its worker threads, where numcodecs does not use blosc's).
    """
    previous = blosc.use_threads
    blosc.use_threads = False
    try:
        return blosc.compress(
            data, _CNAME, BLOSC_CLEVEL, blosc.SHUFFLE, blosc.AUTOBLOCKS, data.dtype.itemsize
        )
    finally:
        blosc.use_threads = previous


_CNAME = BLOSC_CNAME.encode()


def encode_chunk(block: np.ndarray) -> bytes:
    """One chunk's stored bytes: its little-endian bytes, blosc-compressed (:func:`compress`),
    then their CRC32C (4 bytes, little-endian)."""
    packed = compress(np.ascontiguousarray(block, dtype=block.dtype.newbyteorder("<")))
    return packed + np.uint32(google_crc32c.value(packed)).tobytes()


def shard(chunks: list[bytes]) -> bytes:
    """A shard of encoded ``chunks`` (in the shard's C order, none empty): the chunks, then
    the index of (offset, size) pairs as little-endian uint64 and its CRC32C."""
    sizes = np.array([len(c) for c in chunks], dtype="<u8")
    offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype("<u8")
    index = np.stack([offsets, sizes], axis=-1).tobytes()
    crc = np.uint32(google_crc32c.value(index)).tobytes()
    return b"".join([*chunks, index, crc])  # one copy of the chunks (an image shard: MBs)


def array_blobs(
    array: np.ndarray, chunks: tuple[int, ...], shards: tuple[int, ...] | None
) -> Iterator[tuple[str, bytes]]:
    """The stored keys (relative to the array, ``c/i/j...``) and bytes of ``array`` with
    ``chunks`` (and ``shards`` of whole chunks, or None), fill value 0. Partial chunks at the
    array's end are padded with 0, as zarr does; a shard never holds a chunk wholly past the
    end (the writer's shards are rounded to whole chunks of the data)."""
    outer = shards or chunks
    grid = [range(-(-n // c)) for n, c in zip(array.shape, outer, strict=True)]
    for at in product(*grid):
        lo = [i * c for i, c in zip(at, outer, strict=True)]
        key = "c/" + "/".join(str(i) for i in at)
        if shards is None:
            yield key, encode_chunk(_padded(array, lo, chunks))
            continue
        inner = [range(s // c) for s, c in zip(shards, chunks, strict=True)]
        parts = []
        for within in product(*inner):
            start = [a + w * c for a, w, c in zip(lo, within, chunks, strict=True)]
            if any(s >= n for s, n in zip(start, array.shape, strict=True)):
                raise ValueError("a shard would hold an empty chunk")
            parts.append(encode_chunk(_padded(array, start, chunks)))
        yield key, shard(parts)


def _padded(array: np.ndarray, start: list[int], shape: tuple[int, ...]) -> np.ndarray:
    block = array[tuple(slice(s, s + n) for s, n in zip(start, shape, strict=True))]
    if block.shape == tuple(shape):
        return block
    out = np.zeros(shape, dtype=array.dtype)
    out[tuple(slice(0, n) for n in block.shape)] = block
    return out


def array_metadata(
    shape: tuple[int, ...],
    dtype: np.dtype,
    chunks: tuple[int, ...],
    shards: tuple[int, ...] | None,
) -> bytes:
    """The ``zarr.json`` zarr writes for an array of the writer's codecs with ``shape``,
    ``chunks`` and ``shards``: zarr's own document for the dtype and layout (made once, in
    memory), with the shape and chunk shapes set, as zarr dumps it. The document's text is
    kept per layout with a marker for each shape, each filled in as ``json.dumps`` renders
    a list there (its pure-Python indenting encoder took 0.12 ms a document, about 5 ms for
    a group's arrays)."""
    indent = zarr.config.get("json_indent")
    text = _metadata_text(np.dtype(dtype).str, len(shape), shards is not None, indent)
    text = _fill(text, "shape", shape, indent)
    if shards is None:
        return _fill(text, "grid", chunks, indent).encode()
    return _fill(_fill(text, "grid", shards, indent), "inner", chunks, indent).encode()


_MARK = "@gpnet-datagen@"  # a string no zarr document holds


def _fill(text: str, name: str, values: tuple[int, ...], indent: int | str | None) -> str:
    """``text`` with its marker ``name`` (a JSON string, there once) replaced by the list
    of ints ``values`` as ``json.dumps`` with ``indent`` writes it at that place."""
    marker = f'"{_MARK}{name}"'
    at = text.index(marker)
    items = [str(int(v)) for v in values]
    if not items:
        rendered = "[]"
    elif indent is None:
        rendered = "[" + ", ".join(items) + "]"
    else:
        step = " " * indent if isinstance(indent, int) else str(indent)
        line = text[text.rfind("\n", 0, at) + 1 : at]
        base = line[: len(line) - len(line.lstrip(" "))]  # the marker's line's indentation
        inner = "\n" + base + step
        rendered = "[" + inner + ("," + inner).join(items) + "\n" + base + "]"
    return text[:at] + rendered + text[at + len(marker) :]


@lru_cache(maxsize=64)
def _metadata_text(dtype: str, ndim: int, sharded: bool, indent: int | str | None) -> str:
    """The dumped ``zarr.json`` of a layout, its shape and chunk shapes left as markers."""
    document = json.loads(_metadata_template(dtype, ndim, sharded))
    document["shape"] = f"{_MARK}shape"
    document["chunk_grid"]["configuration"]["chunk_shape"] = f"{_MARK}grid"
    if sharded:
        document["codecs"][0]["configuration"]["chunk_shape"] = f"{_MARK}inner"
    return json.dumps(document, allow_nan=True, indent=indent)


def group_metadata_document(attributes: dict[str, Any]) -> bytes:
    """The ``zarr.json`` zarr writes for a group holding ``attributes``, made by zarr's own
    group metadata (no group is created)."""
    from zarr.core.group import GroupMetadata

    buffers = GroupMetadata(attributes=attributes).to_buffer_dict(default_buffer_prototype())
    return buffers["zarr.json"].to_bytes()


@lru_cache(maxsize=64)
def _metadata_template(dtype: str, ndim: int, sharded: bool) -> str:
    from zarr.storage import MemoryStore

    one = (1,) * ndim
    array = zarr.create_array(
        MemoryStore(),
        shape=one,
        dtype=np.dtype(dtype),
        chunks=one,
        shards=one if sharded else None,
        compressors=compressors(),
        fill_value=0,
        config={"write_empty_chunks": True},
    )
    return json.dumps(array.metadata.to_dict())
