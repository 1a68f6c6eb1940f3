"""SHA-256 of a run's raw data file, kept beside it (``<raw>.sha256``) once computed.

The recorder writes it when the run ends (:func:`store_digest`); a report of a run recorded
before that computes it on first demand and keeps it.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

__all__ = ["raw_digest", "store_digest"]

_CHUNK = 4 * 1024 * 1024


def _sidecar(path: Path) -> Path:
    return path.with_name(path.name + ".sha256")


def store_digest(path: Path, digest: str | None = None) -> str | None:
    """Hash ``path`` (hex SHA-256; ``digest`` when the writer hashed what it wrote) and
    write it beside the file; None if there is no file."""
    if not path.exists():
        return None
    if digest is None:
        h = hashlib.sha256()
        with path.open("rb") as f:
            while chunk := f.read(_CHUNK):
                h.update(chunk)
        digest = h.hexdigest()
    _sidecar(path).write_text(f"{digest}  {path.name}\n", encoding="ascii")
    return digest


def raw_digest(path: Path) -> str | None:
    """The stored digest of ``path``, computing and storing it if missing or older."""
    side = _sidecar(path)
    if side.exists() and path.exists() and side.stat().st_mtime >= path.stat().st_mtime:
        text = side.read_text(encoding="ascii").split()
        if text and len(text[0]) == 64:
            return text[0]
    return store_digest(path)
