"""The compiled loops of the storage exports (numba), imported on first use.

Kept apart so that the storage modules import without numba (``tests/test_layering.py``):
the CSV formatter's digit loop (:mod:`server.storage.csvfmt`) and the raw file v2 decoder's
un-shuffle + delta sum (:mod:`server.storage.rawfile`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, error_model="numpy")
def format_kernel(
    block: np.ndarray,
    scales: np.ndarray,
    dec: np.ndarray,
    sep: int,
    newline: np.ndarray,
    out: np.ndarray,
    pairs: np.ndarray,
    p10: np.ndarray,
) -> int:
    """Write the lines of ``block`` (columns x rows) into ``out``; returns the bytes used,
    or -1 if some |value| * 10**d is 2**52 or more (not an exact int64: the caller formats
    the chunk another way). Digits are written right to left, two per lookup in ``pairs``;
    ``p10`` holds 10**0 .. 10**18.
    """
    ncol, n = block.shape
    pos = 0
    for i in range(n):
        for j in range(ncol):
            x = block[j, i]
            if math.isfinite(x):
                v = np.rint(x * scales[j])
                if abs(v) >= 4503599627370496.0:  # 2**52
                    return -1
                a = np.int64(-v) if v < 0.0 else np.int64(v)
                if v < 0.0 and a != 0:
                    out[pos] = 45  # '-'
                    pos += 1
                d = dec[j]
                nint = 1  # digits of the integer part (at least one)
                while nint + d < 19 and a >= p10[nint + d]:
                    nint += 1
                end = pos + nint + (d + 1 if d > 0 else 0)
                p = end
                r = a
                k = 0
                while k < d:  # decimals, right to left
                    if d - k >= 2:
                        m = r % 100
                        r //= 100
                        out[p - 1] = pairs[2 * m + 1]
                        out[p - 2] = pairs[2 * m]
                        p -= 2
                        k += 2
                    else:
                        out[p - 1] = 48 + r % 10
                        r //= 10
                        p -= 1
                        k += 1
                if d > 0:
                    p -= 1
                    out[p] = 46  # '.'
                while r >= 100:
                    m = r % 100
                    r //= 100
                    out[p - 1] = pairs[2 * m + 1]
                    out[p - 2] = pairs[2 * m]
                    p -= 2
                if r >= 10:
                    out[p - 1] = pairs[2 * r + 1]
                    out[p - 2] = pairs[2 * r]
                else:
                    out[p - 1] = 48 + r
                pos = end
            if j < ncol - 1:
                out[pos] = sep
                pos += 1
            else:
                for b in newline:
                    out[pos] = b
                    pos += 1
    return pos


@njit(cache=True, nogil=True)
def undelta4(shuf: np.ndarray, out: np.ndarray) -> None:
    """Un-shuffle n 4-byte deltas (``shuf``: all first bytes, then all second ...) and sum
    them up modulo 2^32 into ``out`` (n uint32)."""
    n = out.shape[0]
    s0, s1, s2, s3 = shuf[:n], shuf[n : 2 * n], shuf[2 * n : 3 * n], shuf[3 * n : 4 * n]
    for i in range(n):  # un-shuffle first (vectorised), then the running sum
        out[i] = (
            np.uint32(s0[i])
            | (np.uint32(s1[i]) << np.uint32(8))
            | (np.uint32(s2[i]) << np.uint32(16))
            | (np.uint32(s3[i]) << np.uint32(24))
        )
    acc = np.uint32(0)
    for i in range(n):
        acc = np.uint32(acc + out[i])
        out[i] = acc


@njit(cache=True, nogil=True)
def undelta8(shuf: np.ndarray, out: np.ndarray) -> None:
    """As :func:`undelta4` for 8-byte values, modulo 2^64."""
    n = out.shape[0]
    acc = np.uint64(0)
    for i in range(n):
        v = np.uint64(0)
        for b in range(8):
            v |= np.uint64(shuf[b * n + i]) << np.uint64(8 * b)
        acc = np.uint64(acc + v)
        out[i] = acc


@njit(cache=True, nogil=True)
def delta4(u: np.ndarray, out: np.ndarray) -> None:
    """The inverse of :func:`undelta4`: differences of n uint32 (modulo 2^32, the first
    against 0) byte-shuffled into ``out`` (4 n bytes: all first bytes, then all second ...)."""
    n = u.shape[0]
    # four output slices and no carried "previous value": LLVM vectorises the loop (4.7x
    # faster than one array indexed n + i, 2 n + i, ... with the previous value carried)
    o0, o1, o2, o3 = out[:n], out[n : 2 * n], out[2 * n : 3 * n], out[3 * n : 4 * n]
    for i in range(n):
        d = np.uint32(u[i] - (u[i - 1] if i > 0 else np.uint32(0)))
        o0[i] = np.uint8(d & np.uint32(0xFF))
        o1[i] = np.uint8((d >> np.uint32(8)) & np.uint32(0xFF))
        o2[i] = np.uint8((d >> np.uint32(16)) & np.uint32(0xFF))
        o3[i] = np.uint8(d >> np.uint32(24))


@njit(cache=True, nogil=True)
def delta8(u: np.ndarray, out: np.ndarray) -> None:
    """As :func:`delta4` for 8-byte values, modulo 2^64 (the inverse of :func:`undelta8`)."""
    n = u.shape[0]
    prev = np.uint64(0)
    for i in range(n):
        v = u[i]
        d = np.uint64(v - prev)
        prev = v
        for b in range(8):
            out[b * n + i] = np.uint8((d >> np.uint64(8 * b)) & np.uint64(0xFF))


@njit(cache=True, nogil=True, error_model="numpy")
def to_counts(x: np.ndarray, quantum: float, tol: float, nan_count: int, out: np.ndarray) -> bool:
    """``x`` (float64) as int32 counts of ``quantum`` into ``out``, NaN/inf as ``nan_count``;
    False (``out`` then undefined) when a value is off the grid by more than ``tol`` counts
    or out of the int32 range. Branch-free, so that LLVM vectorises it."""
    inv = 1.0 / quantum
    limit = 2.0**31 - 1.0
    bad = 0
    for i in range(x.shape[0]):
        v = x[i] * inv
        r = math.floor(v + 0.5)
        finite = abs(v) < np.inf
        bad += finite and (abs(v - r) > tol or abs(r) >= limit)
        out[i] = np.int32(r) if finite and abs(r) < limit else nan_count
    return bad == 0


@njit(cache=True, nogil=True, error_model="numpy")
def to_exact_counts(x: np.ndarray, quantum: float, out: np.ndarray) -> bool:
    """``x`` (float64) as int32 counts of ``quantum`` into ``out`` when every value is
    exactly ``count * quantum`` in float64 (so the reader's product gives it back bit for
    bit); False at the first value that is not (``out`` then undefined)."""
    inv = 1.0 / quantum
    limit = 2.0**31 - 1.0
    for i in range(x.shape[0]):
        r = math.floor(x[i] * inv + 0.5)
        if not (abs(r) < limit and r * quantum == x[i]):
            return False
        out[i] = np.int32(r)
    return True
