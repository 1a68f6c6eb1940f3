"""The raw sample file of one run: append-only, chunked, every chunk length-framed and CRC'd.

Layout (all integers little-endian)::

    file header   magic "HFRRRAW1" (8 B) | json_len u32 | json_crc32 u32 | json (json_len B)
    chunk         chunk header (40 B) | payload
    chunk header  magic "HFCK" | n_rows u32 | first_index u64 | t_first_s f64 | t_last_s f64
                  | payload_crc32 u32 | header_crc32 u32 (CRC-32 of the 36 bytes before it)
    payload       column-major: for each column of the file header, n_rows values of its
                  dtype (``<f8`` or ``<f4``), in the header's column order

The JSON header names the columns (name, dtype, unit), the run id, the nominal sample rate and
the format version. A chunk is written with one ``writev`` call and the file is ``fsync``-ed
at least every flush interval, so after a crash the file is a run of good chunks followed by
at most one torn or garbage tail (a short chunk, a zero-filled tail the filesystem extended
the file with, a chunk whose payload never reached the disk). :class:`RawReader` stops at the
first chunk whose header CRC, magic, length or payload CRC does not check, so a torn record
is always detected and ignored, never mis-read. Readers may open a file that is still being
written: they see the chunks complete at the moment they scan.
"""

from __future__ import annotations

import json
import os
import struct
import zlib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

MAGIC = b"HFRRRAW1"
FORMAT_VERSION = 1
_FILE_HEADER = struct.Struct("<8sII")  # magic, json length, json crc32
CHUNK_MAGIC = b"HFCK"
_CHUNK_BODY = struct.Struct("<4sIQddI")  # magic, n_rows, first_index, t_first, t_last, crc
_CHUNK_CRC = struct.Struct("<I")
CHUNK_HEADER_SIZE = _CHUNK_BODY.size + _CHUNK_CRC.size  # 40 bytes
#: Largest chunk the reader accepts (rows); larger means a corrupt header.
MAX_CHUNK_ROWS = 1 << 22
_MAX_HEADER_JSON = 1 << 20


class RawFormatError(ValueError):
    """The file is not a raw sample file, or its file header is torn or corrupt."""


@dataclass(frozen=True)
class RawColumn:
    """One stored column: its name (SI unit suffix), numpy dtype string and unit."""

    name: str
    dtype: str
    unit: str

    @property
    def itemsize(self) -> int:
        return int(np.dtype(self.dtype).itemsize)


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

    @property
    def end(self) -> int:
        return self.offset + CHUNK_HEADER_SIZE + self.payload_size


def unit_of(name: str) -> str:
    """SI unit from a column name's suffix (``_s``, ``_m``, ``_v``, ``_n``), else ''."""
    for suffix, unit in (("_s", "s"), ("_m", "m"), ("_v", "V"), ("_n", "N")):
        if name.endswith(suffix):
            return unit
    return ""


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class RawWriter:
    """Appends chunks to a new raw file. Not thread-safe: one writer thread owns it.

    The file is created exclusively (an existing file is never overwritten); its header is
    written and ``fsync``-ed, and so is the directory entry, before :meth:`append` returns
    anything.
    """

    def __init__(
        self, path: Path, columns: Sequence[RawColumn], meta: Mapping[str, Any] | None = None
    ) -> None:
        self.path = path
        self.columns = tuple(columns)
        self.row_bytes = sum(c.itemsize for c in self.columns)
        header = {
            "format": "hfrr-raw",
            "version": FORMAT_VERSION,
            "columns": [{"name": c.name, "dtype": c.dtype, "unit": c.unit} for c in columns],
            **dict(meta or {}),
        }
        blob = json.dumps(header, sort_keys=True).encode()
        path.parent.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND, 0o644)
        self.size = 0
        self.rows = 0
        self._write([_FILE_HEADER.pack(MAGIC, len(blob), zlib.crc32(blob)), blob])
        self.sync()
        _fsync_dir(path.parent)

    def _write(self, parts: list[bytes]) -> None:
        total = sum(len(p) for p in parts)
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
        parts = []
        crc = 0
        for c in self.columns:
            a = np.ascontiguousarray(arrays[c.name], dtype=c.dtype)
            if a.shape != (n,):
                raise ValueError(f"column {c.name}: shape {a.shape}, expected ({n},)")
            b = a.tobytes()
            crc = zlib.crc32(b, crc)
            parts.append(b)
        t = np.asarray(arrays["t_s"]) if "t_s" in arrays else np.zeros(1)
        body = _CHUNK_BODY.pack(CHUNK_MAGIC, n, first_index, float(t[0]), float(t[-1]), crc)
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
    """Reads a raw file, complete or still being written, up to its last good chunk."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fd = os.open(path, os.O_RDONLY)
        try:
            self.meta, self.data_start = self._read_header()
        except BaseException:
            os.close(self._fd)
            raise
        self.columns = tuple(
            RawColumn(c["name"], c["dtype"], c.get("unit", "")) for c in self.meta["columns"]
        )
        self.row_bytes = sum(c.itemsize for c in self.columns)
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
        if meta.get("version") != FORMAT_VERSION:
            raise RawFormatError(f"{self.path}: unsupported version {meta.get('version')}")
        return meta, _FILE_HEADER.size + length

    def chunks(self) -> list[ChunkInfo]:
        """Every complete chunk (headers checked, payloads within the file), in order.

        Payload CRCs are checked when a chunk is read (:meth:`read`); the scan only reads
        the 40-byte chunk headers, so it is fast on long runs.
        """
        size = os.fstat(self._fd).st_size
        out: list[ChunkInfo] = []
        pos = self.data_start
        self.torn_reason = None
        while pos < size:
            head = os.pread(self._fd, CHUNK_HEADER_SIZE, pos)
            reason = self._check_header(head)
            if reason is not None:
                self.torn_reason = reason
                break
            _magic, n, first, t0, t1, pcrc = _CHUNK_BODY.unpack(head[: _CHUNK_BODY.size])
            info = ChunkInfo(pos, n, first, t0, t1, pcrc, n * self.row_bytes)
            if info.end > size:
                self.torn_reason = "payload beyond the end of the file"
                break
            out.append(info)
            pos = info.end
        self.torn_bytes = size - pos
        return out

    @staticmethod
    def _check_header(head: bytes) -> str | None:
        if len(head) < CHUNK_HEADER_SIZE:
            return "chunk header torn"
        body = head[: _CHUNK_BODY.size]
        (crc,) = _CHUNK_CRC.unpack(head[_CHUNK_BODY.size :])
        if zlib.crc32(body) != crc:
            return "chunk header CRC mismatch"
        magic, n, *_ = _CHUNK_BODY.unpack(body)
        if magic != CHUNK_MAGIC or not 0 < n <= MAX_CHUNK_ROWS:
            return "chunk header corrupt"
        return None

    def read(self, info: ChunkInfo) -> dict[str, np.ndarray] | None:
        """The columns of one chunk (read-only arrays), or None if its payload CRC fails."""
        blob = os.pread(self._fd, info.payload_size, info.offset + CHUNK_HEADER_SIZE)
        if len(blob) != info.payload_size or zlib.crc32(blob) != info.payload_crc:
            return None
        out: dict[str, np.ndarray] = {}
        pos = 0
        for c in self.columns:
            nbytes = info.n_rows * c.itemsize
            out[c.name] = np.frombuffer(blob, dtype=c.dtype, count=info.n_rows, offset=pos)
            pos += nbytes
        return out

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
