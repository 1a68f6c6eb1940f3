"""Give the heap's free memory back to the OS at a run's end (glibc ``malloc_trim``).

A run at ``--speed max`` allocates and frees large numpy buffers (blocks of 20,000 samples,
chunk payloads, the cycles read back for the conformance) from several threads, so from
several glibc arenas. glibc's mmap threshold rises to the largest buffer freed (up to
32 MB), after which such buffers come from the arenas, and freed arena memory stays in the
process: RSS rose in steps at each run's end (``bench/soak.py``). ``malloc_trim(0)`` returns
the free pages of every arena; :func:`limit_arenas` caps the arenas at
:data:`MALLOC_ARENAS` (glibc's default is 8 per core; each thread that allocates may get its
own, and memory freed by another thread stays in the arena it came from), which halved the
growth over six runs. ``MALLOC_ARENA_MAX`` in the environment takes precedence. Elsewhere than
glibc both do nothing.
"""

from __future__ import annotations

import ctypes
import logging
import os
from collections.abc import Callable
from functools import cache

log = logging.getLogger("hfrr.storage")

#: glibc arenas at most (set by :func:`limit_arenas`).
MALLOC_ARENAS = 2
_M_ARENA_MAX = -8  # mallopt parameter number (malloc.h)


@cache
def _libc() -> ctypes.CDLL | None:
    try:
        return ctypes.CDLL("libc.so.6")
    except OSError:
        return None


def limit_arenas() -> bool:
    """Cap glibc's malloc arenas at MALLOC_ARENAS (for arenas created from now on); True
    when set. Call before the threads that allocate are started."""
    libc = _libc()
    if libc is None or "MALLOC_ARENA_MAX" in os.environ or not hasattr(libc, "mallopt"):
        return False
    return bool(libc.mallopt(ctypes.c_int(_M_ARENA_MAX), ctypes.c_int(MALLOC_ARENAS)))


@cache
def _malloc_trim() -> Callable[[int], int] | None:
    libc = _libc()
    if libc is None:
        return None
    trim = getattr(libc, "malloc_trim", None)
    if trim is None:
        return None
    trim.argtypes = [ctypes.c_size_t]
    trim.restype = ctypes.c_int
    fn: Callable[[int], int] = trim
    return fn


def release_free_memory() -> bool:
    """Return free heap pages to the OS; True when glibc released some."""
    trim = _malloc_trim()
    if trim is None:
        return False
    try:
        return bool(trim(0))
    except OSError as exc:  # pragma: no cover - a libc without it behaves as absent
        log.debug("malloc_trim failed: %s", exc)
        return False
