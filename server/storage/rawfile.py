"""The raw sample file of one run: append-only, chunked, every chunk length-framed and CRC'd.

Layout (all integers little-endian)::

    file header   magic "HFRRRAW1" (8 B) | json_len u32 | json_crc32 u32 | json (json_len B)
    chunk (v2)    magic "HFC2" | n_rows u32 | first_index u64 | t_first_s f64 | t_last_s f64
                  | payload_len u32 | payload_crc32 u32 | header_crc32 u32 (CRC-32 of the
                  40 bytes before it) | payload (payload_len B)
    payload (v2)  one zstd frame of: one flag byte per column, then per column its n_rows
                  values as unsigned integers of the column's item size, delta-coded
                  (modulo 2^bits) and byte-shuffled (all first bytes, then all second ...)
    chunk (v1)    magic "HFCK" | n_rows | first_index | t_first_s | t_last_s | payload_crc32
                  | header_crc32 | payload: per column n_rows raw values of its dtype

The JSON header names the columns (name, dtype, unit, quantum), the run id, the nominal
sample rate and the format ``version`` (1 or 2; both are read, version 2 is written). A
column with a ``quantum`` (the encoder position: 0.5 um) is stored as int32 counts of it and
read back as float64 counts * quantum, NaN as the count -2^31; a chunk whose values are not
on that grid stores the column as float64 instead (flag 1), so nothing is ever rounded.
Float columns keep their dtype bit for bit (the delta is taken on their bit patterns). See
docs/storage.md for the sizes and the choice of zstd.

A chunk is written with one ``writev`` call and the file is ``fsync``-ed at least every
flush interval, so after a crash the file is a run of good chunks followed by at most one
torn or garbage tail (a short chunk, a zero-filled tail the filesystem extended the file
with, a chunk whose payload never reached the disk). :class:`RawReader` stops at the first
chunk whose header CRC, magic, length or payload CRC does not check, so a torn record is
always detected and ignored, never mis-read. Readers may open a file that is still being
written: they see the chunks complete at the moment they scan.
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
import zlib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zstandard

from server.params import CONTROL_PERIOD_S

MAGIC = b"HFRRRAW1"
FORMAT_VERSION = 2
READ_VERSIONS = (1, 2)
_FILE_HEADER = struct.Struct("<8sII")  # magic, json length, json crc32
CHUNK_MAGIC = b"HFC2"
CHUNK_MAGIC_V1 = b"HFCK"
_CHUNK_BODY = struct.Struct("<4sIQddII")  # magic, n_rows, first, t_first, t_last, len, crc
_CHUNK_BODY_V1 = struct.Struct("<4sIQddI")  # magic, n_rows, first, t_first, t_last, crc
_CHUNK_CRC = struct.Struct("<I")
CHUNK_HEADER_SIZE = _CHUNK_BODY.size + _CHUNK_CRC.size  # 44 bytes
CHUNK_HEADER_SIZE_V1 = _CHUNK_BODY_V1.size + _CHUNK_CRC.size  # 40 bytes
#: Largest chunk the reader accepts (rows); larger means a corrupt header.
MAX_CHUNK_ROWS = 1 << 22
_MAX_HEADER_JSON = 1 << 20
#: zstd level: -1 (the first "fast" level) compresses the shuffled deltas of a driven ISO
#: run within 5 % of level 1 and a third faster (docs/storage.md).
ZSTD_LEVEL = -1
#: Count standing for NaN in a quantised column.
NAN_COUNT = -(2**31)
#: Flag bytes of a column in a v2 chunk.
_AS_SPECIFIED = 0
_AS_FLOAT64 = 1  # a quantised column whose values were off its grid in this chunk
#: |value / quantum - round(value / quantum)| up to this is "on the grid" (float32 inputs).
_GRID_TOL = 1e-3

#: Sample columns stored as integer counts of a quantum (unit of the column); one line each.
QUANTA: dict[str, float] = {
    "position_m": 5e-7,  # encoder resolution, Table II
    "t_s": CONTROL_PERIOD_S,  # the sample clock: sample index x control period
}
#: Quantised columns stored as counts only where every value of a chunk is exactly
#: count x quantum (read back bit for bit), else as float64: rig time is never rounded.
EXACT_QUANTA = frozenset({"t_s"})


class RawFormatError(ValueError):
    """The file is not a raw sample file, or its file header is torn or corrupt."""


@dataclass(frozen=True)
class RawColumn:
    """One stored column: its name (SI unit suffix), numpy dtype string and unit.

    ``quantum`` > 0 (in ``unit``) stores the values as integer counts of it (``dtype`` then
    an integer type, ``<i4``); reading gives float64 values again.
    """

    name: str
    dtype: str
    unit: str
    quantum: float = 0.0

    @property
    def itemsize(self) -> int:
        return int(np.dtype(self.dtype).itemsize)

    @property
    def read_dtype(self) -> np.dtype[Any]:
        """The dtype :meth:`RawReader.read` gives this column."""
        return np.dtype(np.float64) if self.quantum > 0 else np.dtype(self.dtype)


def sample_column(name: str) -> RawColumn:
    """How a sample column is stored: a column of :data:`QUANTA` as int32 counts (``t_s``
    as counts of the control period where that is exact, else float64: rig time must stay
    exact over hours), every other as float32 (all the rigs' analog channels are resolved
    far coarser than float32's 6e-8; docs/storage.md)."""
    if name in QUANTA:
        return RawColumn(name, "<i4", unit_of(name), QUANTA[name])
    return RawColumn(name, "<f4", unit_of(name))


@dataclass(frozen=True)
class ChunkInfo:
    """Where one chunk lives in the file and what it covers (rig time, s)."""

    offset: int
    n_rows: int
    first_index: int
    t_first_s: float
    t_last_s: float
    payload_crc: int
    payload_size: int
    header_size: int = CHUNK_HEADER_SIZE

    @property
    def end(self) -> int:
        return self.offset + self.header_size + self.payload_size


#: A name's suffix -> its unit (names carry their units: ``t_s``, ``position_m``, ...).
UNIT_SUFFIXES = (
    ("_s", "s"),
    ("_m", "m"),
    ("_um", "µm"),
    ("_v", "V"),
    ("_n", "N"),
    ("_c", "°C"),
    ("_pct", "%"),
)
#: Names that count (no unit).
COUNT_NAMES = frozenset({"index", "idx"})


def unit_of(name: str) -> str:
    """The unit of a stored or exported column (or figure) from its name's suffix
    (:data:`UNIT_SUFFIXES`); '' for a count, '1' for a ratio (THD, mu, heater duty)."""
    if name in COUNT_NAMES:
        return ""
    for suffix, unit in UNIT_SUFFIXES:
        if name.endswith(suffix):
            return unit
    return "1"


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _uint(itemsize: int) -> np.dtype[Any]:
    return np.dtype(f"<u{itemsize}")


def _pack(a: np.ndarray) -> bytes:
    """Delta (modulo 2^bits) of the values' bit patterns, byte-shuffled."""
    u = np.ascontiguousarray(a).view(_uint(a.itemsize))
    d = np.empty_like(u)
    d[:1] = u[:1]
    np.subtract(u[1:], u[:-1], out=d[1:])
    return d.view(np.uint8).reshape(-1, a.itemsize).T.tobytes()


def _payload(encoded: list[tuple[int, np.ndarray]], n: int) -> np.ndarray:
    """A v2 chunk's payload before compression: the columns' flag bytes, then each column
    as :func:`_pack` makes it (compiled, without the GIL, for 4- and 8-byte values)."""
    from server.storage.compiled import delta4, delta8  # numba: on first use only

    k = len(encoded)
    out = np.empty(k + n * sum(a.itemsize for _, a in encoded), dtype=np.uint8)
    out[:k] = [f for f, _ in encoded]
    pos = k
    for _, a in encoded:
        size = a.itemsize * n
        part = out[pos : pos + size]
        u = np.ascontiguousarray(a).view(_uint(a.itemsize))
        if a.itemsize == 4:
            delta4(u, part)
        elif a.itemsize == 8:
            delta8(u, part)
        else:
            part[:] = np.frombuffer(_pack(a), dtype=np.uint8)
        pos += size
    return out


def _unpack(blob: memoryview, n: int, dtype: np.dtype[Any]) -> np.ndarray:
    from server.storage.compiled import undelta4, undelta8  # numba: on first use only

    size = dtype.itemsize
    shuf = np.frombuffer(blob, dtype=np.uint8, count=n * size)
    if size == 4:
        out4 = np.empty(n, dtype=np.uint32)
        undelta4(shuf, out4)
        return out4.view(dtype)
    if size == 8:
        out8 = np.empty(n, dtype=np.uint64)
        undelta8(shuf, out8)
        return out8.view(dtype)
    d = np.ascontiguousarray(shuf.reshape(size, n).T).view(_uint(size)).reshape(n)
    return np.cumsum(d, dtype=d.dtype).view(dtype)


def _from_counts(c: RawColumn, counts: np.ndarray) -> np.ndarray:
    out = counts.astype(np.float64) * c.quantum
    out[counts == NAN_COUNT] = np.nan
    return out


def _encode_column(c: RawColumn, a: Any, n: int) -> tuple[int, np.ndarray]:
    """Column ``c``'s ``n`` values as a v2 chunk stores them: (flag, array)."""
    x = np.asarray(a)
    if x.shape != (n,):
        raise ValueError(f"column {c.name}: shape {x.shape}, expected ({n},)")
    if c.quantum > 0:
        from server.storage.compiled import to_counts, to_exact_counts  # numba: when used

        x64 = np.ascontiguousarray(x, dtype=np.float64)
        counts = np.empty(n, dtype=np.int32)
        if c.name in EXACT_QUANTA:
            on_grid = to_exact_counts(x64, c.quantum, counts)
        else:
            on_grid = to_counts(x64, c.quantum, _GRID_TOL, NAN_COUNT, counts)
        if not on_grid:
            return _AS_FLOAT64, x64
        return _AS_SPECIFIED, counts
    return _AS_SPECIFIED, np.ascontiguousarray(x, dtype=c.dtype)


def warm_up() -> None:
    """Encode and decode a small v2 chunk in memory, so that numba loads the compiled
    encoders and decoders now (its first call of the process costs about a second with the
    GIL held: :mod:`server.runs.warmup`). The same column kinds and argument types as a
    run's: a sample clock, an encoder position (on and off its grid), a float32 channel and
    a float64 one."""
    n = 4
    t = np.arange(n) * CONTROL_PERIOD_S
    cases = [
        (sample_column("t_s"), t),
        (sample_column("position_m"), np.arange(n) * QUANTA["position_m"]),
        (sample_column("position_m"), np.full(n, 0.3 * QUANTA["position_m"])),
        (sample_column("voltage_v"), np.zeros(n)),
        (RawColumn("t_s", "<f8", "s"), t),
    ]
    encoded = [_encode_column(c, a, n) for c, a in cases]
    blob = memoryview(_payload(encoded, n).tobytes())
    pos = len(encoded)
    for _, a in encoded:
        _unpack(blob[pos:], n, a.dtype)
        pos += a.itemsize * n


class RawWriter:
    """Appends chunks to a new raw file. Not thread-safe: one writer thread owns it.

    The file is created exclusively (an existing file is never overwritten); its header is
    written and ``fsync``-ed, and so is the directory entry, before :meth:`append` returns
    anything. ``version=1`` writes the old uncompressed format (for compatibility tests).
    """

    def __init__(
        self,
        path: Path,
        columns: Sequence[RawColumn],
        meta: Mapping[str, Any] | None = None,
        *,
        version: int = FORMAT_VERSION,
    ) -> None:
        if version not in READ_VERSIONS:
            raise ValueError(f"unknown raw format version {version}")
        if version == 1 and any(c.quantum > 0 for c in columns):
            raise ValueError("format version 1 has no quantised columns")
        self.path = path
        self.version = version
        self.columns = tuple(columns)
        self.row_bytes = sum(c.itemsize for c in self.columns)
        cols: list[dict[str, Any]] = []
        for c in self.columns:
            spec: dict[str, Any] = {"name": c.name, "dtype": c.dtype, "unit": c.unit}
            if c.quantum > 0:
                spec["quantum"] = c.quantum
            cols.append(spec)
        header = {"format": "hfrr-raw", "version": version, "columns": cols, **dict(meta or {})}
        blob = json.dumps(header, sort_keys=True).encode()
        self._zstd = zstandard.ZstdCompressor(level=ZSTD_LEVEL)
        path.parent.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND, 0o644)
        self.size = 0
        self.rows = 0
        #: SHA-256 of everything written (the file's digest once closed, without a re-read)
        self.sha256 = hashlib.sha256()
        self._write([_FILE_HEADER.pack(MAGIC, len(blob), zlib.crc32(blob)), blob])
        self.sync()
        _fsync_dir(path.parent)

    def _write(self, parts: list[bytes]) -> None:
        total = sum(len(p) for p in parts)
        for p in parts:
            self.sha256.update(p)
        done = os.writev(self._fd, parts)
        if done != total:  # a short write: finish it (regular files rarely do this)
            rest = b"".join(parts)[done:]
            while rest:
                n = os.write(self._fd, rest)
                rest = rest[n:]
        self.size += total

    def append(self, first_index: int, arrays: Mapping[str, np.ndarray]) -> int:
        """Append one chunk (every column, same length); returns the bytes written."""
        n = int(np.asarray(arrays[self.columns[0].name]).shape[0])
        if n == 0:
            return 0
        if n > MAX_CHUNK_ROWS:
            raise ValueError(f"chunk of {n} rows exceeds {MAX_CHUNK_ROWS}")
        encoded = [_encode_column(c, arrays[c.name], n) for c in self.columns]
        t = np.asarray(arrays["t_s"]) if "t_s" in arrays else np.zeros(1)
        t_first, t_last = float(t[0]), float(t[-1])
        if self.version == 1:
            parts = [a.tobytes() for _, a in encoded]
            crc = 0
            for b in parts:
                crc = zlib.crc32(b, crc)
            body = _CHUNK_BODY_V1.pack(CHUNK_MAGIC_V1, n, first_index, t_first, t_last, crc)
        else:
            payload = self._zstd.compress(_payload(encoded, n).data)
            crc = zlib.crc32(payload)
            body = _CHUNK_BODY.pack(CHUNK_MAGIC, n, first_index, t_first, t_last, len(payload), crc)
            parts = [payload]
        before = self.size
        self._write([body, _CHUNK_CRC.pack(zlib.crc32(body)), *parts])
        self.rows += n
        return self.size - before

    def sync(self) -> None:
        """``fsync`` the file: everything appended so far survives a crash or power loss."""
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            try:
                self.sync()
            finally:
                os.close(self._fd)
                self._fd = -1


class RawReader:
    """Reads a raw file (format version 1 or 2), complete or still being written, up to its
    last good chunk."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fd = os.open(path, os.O_RDONLY)
        try:
            self.meta, self.data_start = self._read_header()
        except BaseException:
            os.close(self._fd)
            raise
        self.version = int(self.meta["version"])
        self.columns = tuple(
            RawColumn(c["name"], c["dtype"], c.get("unit", ""), float(c.get("quantum", 0.0)))
            for c in self.meta["columns"]
        )
        self.row_bytes = sum(c.itemsize for c in self.columns)
        self.header_size = CHUNK_HEADER_SIZE if self.version >= 2 else CHUNK_HEADER_SIZE_V1
        #: bytes after the last good chunk at the last scan (a torn tail), and its reason
        self.torn_bytes = 0
        self.torn_reason: str | None = None

    def __enter__(self) -> RawReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def _read_header(self) -> tuple[dict[str, Any], int]:
        head = os.pread(self._fd, _FILE_HEADER.size, 0)
        if len(head) < _FILE_HEADER.size:
            raise RawFormatError(f"{self.path}: file header torn ({len(head)} bytes)")
        magic, length, crc = _FILE_HEADER.unpack(head)
        if magic != MAGIC:
            raise RawFormatError(f"{self.path}: not an HFRR raw file (magic {magic!r})")
        if length > _MAX_HEADER_JSON:
            raise RawFormatError(f"{self.path}: header length {length} is corrupt")
        blob = os.pread(self._fd, length, _FILE_HEADER.size)
        if len(blob) < length or zlib.crc32(blob) != crc:
            raise RawFormatError(f"{self.path}: file header torn or corrupt")
        meta = json.loads(blob)
        if meta.get("version") not in READ_VERSIONS:
            raise RawFormatError(f"{self.path}: unsupported version {meta.get('version')}")
        return meta, _FILE_HEADER.size + length

    def chunks(self) -> list[ChunkInfo]:
        """Every complete chunk (headers checked, payloads within the file), in order.

        Payload CRCs are checked when a chunk is read (:meth:`read`); the scan only reads
        the chunk headers, so it is fast on long runs.
        """
        size = os.fstat(self._fd).st_size
        out: list[ChunkInfo] = []
        pos = self.data_start
        self.torn_reason = None
        hs = self.header_size
        while pos < size:
            head = os.pread(self._fd, hs, pos)
            reason = self._check_header(head)
            if reason is not None:
                self.torn_reason = reason
                break
            if self.version >= 2:
                _m, n, first, t0, t1, plen, pcrc = _CHUNK_BODY.unpack(head[: _CHUNK_BODY.size])
            else:
                _m, n, first, t0, t1, pcrc = _CHUNK_BODY_V1.unpack(head[: _CHUNK_BODY_V1.size])
                plen = n * self.row_bytes
            info = ChunkInfo(pos, n, first, t0, t1, pcrc, plen, hs)
            if info.end > size:
                self.torn_reason = "payload beyond the end of the file"
                break
            out.append(info)
            pos = info.end
        self.torn_bytes = size - pos
        return out

    def _check_header(self, head: bytes) -> str | None:
        body_struct = _CHUNK_BODY if self.version >= 2 else _CHUNK_BODY_V1
        if len(head) < self.header_size:
            return "chunk header torn"
        body = head[: body_struct.size]
        (crc,) = _CHUNK_CRC.unpack(head[body_struct.size :])
        if zlib.crc32(body) != crc:
            return "chunk header CRC mismatch"
        magic, n, *_ = body_struct.unpack(body)
        expected = CHUNK_MAGIC if self.version >= 2 else CHUNK_MAGIC_V1
        if magic != expected or not 0 < n <= MAX_CHUNK_ROWS:
            return "chunk header corrupt"
        return None

    def read(self, info: ChunkInfo) -> dict[str, np.ndarray] | None:
        """The columns of one chunk, or None if its payload CRC fails (or, v2, it does not
        decompress to the size its header implies)."""
        blob = os.pread(self._fd, info.payload_size, info.offset + info.header_size)
        if len(blob) != info.payload_size or zlib.crc32(blob) != info.payload_crc:
            return None
        if self.version >= 2:
            return self._decode_v2(blob, info.n_rows)
        out: dict[str, np.ndarray] = {}
        pos = 0
        for c in self.columns:
            out[c.name] = np.frombuffer(blob, dtype=c.dtype, count=info.n_rows, offset=pos)
            pos += info.n_rows * c.itemsize
        return out

    def _decode_v2(self, blob: bytes, n: int) -> dict[str, np.ndarray] | None:
        ncol = len(self.columns)
        try:
            raw = zstandard.ZstdDecompressor().decompress(blob, max_output_size=ncol + 8 * n * ncol)
        except zstandard.ZstdError:
            return None
        view = memoryview(raw)
        out: dict[str, np.ndarray] = {}
        pos = ncol
        for j, c in enumerate(self.columns):
            flag = raw[j] if j < len(raw) else -1
            dtype = np.dtype(np.float64) if flag == _AS_FLOAT64 else np.dtype(c.dtype)
            if flag not in (_AS_SPECIFIED, _AS_FLOAT64) or pos + n * dtype.itemsize > len(raw):
                return None
            a = _unpack(view[pos:], n, dtype)
            pos += n * dtype.itemsize
            if c.quantum > 0 and flag == _AS_SPECIFIED:
                a = _from_counts(c, a)
            out[c.name] = a
        return out if pos == len(raw) else None

    def iter_chunks(
        self, t_from_s: float | None = None, t_to_s: float | None = None
    ) -> Iterator[tuple[ChunkInfo, dict[str, np.ndarray]]]:
        """Good chunks in order (rig time within [t_from_s, t_to_s] if given, by chunk
        bounds); stops at the first chunk whose payload CRC fails (a torn tail)."""
        for info in self.chunks():
            if t_to_s is not None and info.t_first_s > t_to_s:
                return
            if t_from_s is not None and info.t_last_s < t_from_s:
                continue
            cols = self.read(info)
            if cols is None:
                self.torn_reason = "payload CRC mismatch"
                return
            yield info, cols

    def count(self) -> int:
        """Samples in the good chunks (payload CRCs checked)."""
        return sum(info.n_rows for info, _ in self.iter_chunks())

    def first_time(self) -> float | None:
        """Rig time of the first sample (s), or None if there are no samples."""
        chunks = self.chunks()
        return chunks[0].t_first_s if chunks else None
