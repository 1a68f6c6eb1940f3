"""The lab's shared copy of a rig's run files (issue 16): ``HFRR_SHARED_DATA_DIR``.

The rig keeps writing its own files (``data_dir/runs/...``: the fast path). A
:class:`Replicator` thread of its own copies each file's new bytes to the same relative path
under ``<shared>/<rig_id>/`` (a lab NAS mount) and ``fsync`` s them, so a slow or hung
network share never holds up the recorder's writer thread (it only records, under a lock,
the size a file has reached). The writer notes each file's size after it has ``fsync`` ed
it locally (every flush interval, 0.5 s, and at the run's end), and the replicator copies
up to that size, never past it: the shared copy is always a byte prefix of what is durable
on the rig. The raw formats are append-only, CRC'd per chunk with the torn tail ignored
(:mod:`server.storage.rawfile`), so any rig's readers read a shared copy unchanged, while
it grows, and a copy cut mid-chunk (the rig killed while copying) reads up to its last
whole chunk. After a restart :meth:`Replicator.catch_up` notes every local run file again
and the copy resumes from the shared file's size (a copy whose first bytes differ from the
local file, or that is longer, is replaced whole, atomically).

Files that are rewritten rather than appended (the SHA-256 sidecar, a raw file swapped by
retention) are copied whole to a temporary name and renamed over (:meth:`Replicator.replace`);
a deleted run's copies are removed (:meth:`Replicator.remove`). A failing share is logged
and retried every ``retry_s``; the rig's run is not affected. The shared directory itself
must exist (it is never created here, so an unmounted share is an error, not a copy onto
the rig's own disk); ``<rig_id>/runs`` below it is created as needed.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from server.storage.rawfile import _fsync_dir

log = logging.getLogger("hfrr.storage")

#: Bytes copied per read/write call.
PIECE = 1 << 20
#: Leading bytes compared when resuming a copy after a restart (the file header).
HEAD_CHECK = 4096
#: Replication lags kept for :attr:`Replicator.lags_s`.
MAX_LAGS = 10_000


def replica_root(shared_dir: Path, rig_id: str) -> Path:
    """Where a rig's copies live: ``<shared>/<rig_id>`` (relative paths as in data_dir)."""
    return Path(shared_dir) / rig_id


@dataclass
class _Want:
    size: int  # bytes to reach (append) or -1: copy whole (replace) / -2: remove
    noted_at: float = field(default_factory=time.monotonic)
    dst: Path | None = None  # a removal outside this rig's copies (another rig's run)


class _Run(Protocol):
    """What the replicator needs of the recorder's OpenRun."""

    @property
    def path(self) -> Path: ...
    @property
    def failed(self) -> str | None: ...
    @property
    def writers(self) -> Sequence[Any]: ...


class Replicator:
    """Copies ``data_dir/<rel>`` to ``<shared>/<rig_id>/<rel>``; see the module docstring.
    Every method but :meth:`wait` and :meth:`close` returns at once."""

    def __init__(
        self, data_dir: Path, shared_dir: Path, rig_id: str, *, retry_s: float = 2.0
    ) -> None:
        self.local = Path(data_dir)
        self.root = replica_root(shared_dir, rig_id)
        self.retry_s = retry_s
        #: bytes of each file known to be on the share (fsync'ed there)
        self.copied: dict[str, int] = {}
        #: seconds from a size noted to it being synced on the share (bench, tests)
        self.lags_s: list[float] = []
        #: the last error of the share (None while it works)
        self.error: str | None = None
        self._want: dict[str, _Want] = {}
        self._cv = threading.Condition()
        self._busy = False
        self._closed = False
        self._thread = threading.Thread(target=self._loop, name="hfrr-replica", daemon=True)
        self._thread.start()

    # -- called by the recorder (any thread; never blocks on the share) -------------------
    def note_run(self, run: _Run, *, ended: bool = False) -> None:
        """The run's files were just synced: copy them up to their sizes; at its ``end``
        also its SHA-256 sidecar (whole)."""
        if run.failed is not None:
            return
        for w in run.writers:
            if w is not None:
                self.note(w.path, w.size)
        if ended:
            self.replace(run.path.with_name(run.path.name + ".sha256"))

    def remove_run(self, row: Any, own_rig_id: str) -> None:
        """A run was deleted: remove its shared copies (another rig's too: the shared
        database no longer names them)."""
        for rel in (row.raw_path, row.slow_path, row.cycles_path):
            if not rel:
                continue
            if row.rig_id == own_rig_id:
                self.remove(self.local / rel)
            else:
                dst = replica_root(self.root.parent, row.rig_id) / rel
                with self._cv:
                    self._want[f"{row.rig_id}:{rel}"] = _Want(-2, dst=dst)
                    self._cv.notify()

    def note(self, path: Path, size: int) -> None:
        """``path`` (under data_dir) is durable up to ``size`` bytes: copy up to there."""
        rel = self._rel(path)
        if rel is None:
            return
        with self._cv:
            want = self._want.get(rel)
            if want is not None and want.size < 0:
                return  # a whole copy or a removal is pending: it covers this
            if want is None or size > want.size:
                self._want[rel] = _Want(size, want.noted_at if want else time.monotonic())
            self._cv.notify()

    def replace(self, path: Path) -> None:
        """``path`` was rewritten (not appended): copy it whole (or remove the copy if the
        local file is gone)."""
        self._set(path, -1)

    def remove(self, path: Path) -> None:
        """The local ``path`` was deleted: delete its copy."""
        self._set(path, -2)

    def catch_up(self, paths: Iterable[Path]) -> None:
        """After a restart (or with a share new to this rig): note every local file with its
        size on disk, checking the resumed copies' first bytes."""
        for p in paths:
            rel = self._rel(p)
            with contextlib.suppress(OSError):
                size = p.stat().st_size
                with self._cv:
                    self.copied.pop(rel or "", None)  # unknown: measured at copy time
                self.note(p, size)

    def wait(self, timeout_s: float = 30.0) -> bool:
        """True once everything noted so far is on the share (False on timeout)."""
        end = time.monotonic() + timeout_s
        with self._cv:
            while self._want or self._busy:
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(min(left, 0.05))
        return True

    def close(self, timeout_s: float = 30.0) -> None:
        """Copy what is noted (within ``timeout_s``), then stop the thread."""
        self.wait(timeout_s)
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        self._thread.join(timeout_s)

    # -- the thread ---------------------------------------------------------------------
    def _rel(self, path: Path) -> str | None:
        """``path`` relative to the data directory (None, logged: not a file of it)."""
        try:
            return Path(path).relative_to(self.local).as_posix()
        except ValueError:
            log.warning("shared copy: %s is outside %s; not copied", path, self.local)
            return None

    def _set(self, path: Path, size: int) -> None:
        rel = self._rel(path)
        if rel is None:
            return
        with self._cv:
            self._want[rel] = _Want(size)
            self._cv.notify()

    def _loop(self) -> None:
        while True:
            with self._cv:
                while not self._want and not self._closed:
                    self._cv.wait()
                if not self._want:
                    return
                rel = next(iter(self._want))
                want = self._want.pop(rel)
                self._busy = True
            ok = self._apply(rel, want)
            with self._cv:
                self._busy = False
                if not ok and rel not in self._want:
                    self._want[rel] = want  # retried after a pause
                self._cv.notify_all()
                closed = self._closed
            if not ok:
                if closed:
                    return
                time.sleep(self.retry_s)

    def _apply(self, rel: str, want: _Want) -> bool:
        src, dst = self.local / rel, want.dst or self.root / rel
        try:
            self._do(rel, want, src, dst)
        except Exception as exc:  # OSError mostly; anything else must not end the thread
            if self.error is None:
                log.error("shared copy of %s failed (retrying): %s", rel, exc)
            self.error = f"{rel}: {exc}"
            return False
        if self.error is not None:
            log.warning("shared copies work again (after: %s)", self.error)
            self.error = None
        return True

    def _do(self, rel: str, want: _Want, src: Path, dst: Path) -> None:
        share = self.root.parent
        if not share.is_dir():  # never made here: an unmounted share would fill the rig's disk
            raise FileNotFoundError(f"the shared directory {share} is not there (not mounted?)")
        if want.size == -2:
            dst.unlink(missing_ok=True)
            self.copied.pop(rel, None)
        elif want.size == -1:
            self._copy_whole(src, dst, rel)
        else:
            self._append(src, dst, rel, want.size)
            self.lags_s.append(time.monotonic() - want.noted_at)
            del self.lags_s[:-MAX_LAGS]

    def _append(self, src: Path, dst: Path, rel: str, upto: int) -> None:
        have = self.copied.get(rel)
        if have is None:
            have = self._resume_point(src, dst)
            if have is None:
                self._copy_whole(src, dst, rel)
                return
        if have >= upto:
            self.copied[rel] = have
            return
        created = not dst.exists()
        dst.parent.mkdir(parents=True, exist_ok=True)
        fd_in = os.open(src, os.O_RDONLY)
        try:
            fd_out = os.open(dst, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
            try:
                _copy_range(fd_in, fd_out, have, upto)
                os.fsync(fd_out)
            finally:
                os.close(fd_out)
        finally:
            os.close(fd_in)
        if created:
            _fsync_dir(dst.parent)
        self.copied[rel] = upto

    def _resume_point(self, src: Path, dst: Path) -> int | None:
        """Bytes of ``dst`` that are a prefix of ``src`` (0: no copy yet), or None when the
        copy must be made again whole (longer than the local file, or its head differs)."""
        try:
            have = dst.stat().st_size
        except FileNotFoundError:
            return 0
        if have > src.stat().st_size:
            return None
        n = min(have, HEAD_CHECK)
        with src.open("rb") as a, dst.open("rb") as b:
            return have if a.read(n) == b.read(n) else None

    def _copy_whole(self, src: Path, dst: Path, rel: str) -> None:
        if not src.exists():
            dst.unlink(missing_ok=True)
            self.copied.pop(rel, None)
            return
        dst.parent.mkdir(parents=True, exist_ok=True)
        tmp = dst.with_name(dst.name + ".replica.tmp")
        fd_in = os.open(src, os.O_RDONLY)
        try:
            size = os.fstat(fd_in).st_size
            fd_out = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            try:
                _copy_range(fd_in, fd_out, 0, size)
                os.fsync(fd_out)
            finally:
                os.close(fd_out)
        finally:
            os.close(fd_in)
        os.replace(tmp, dst)
        _fsync_dir(dst.parent)
        self.copied[rel] = size


def _copy_range(fd_in: int, fd_out: int, start: int, end: int) -> None:
    pos = start
    while pos < end:
        piece = os.pread(fd_in, min(PIECE, end - pos), pos)
        if not piece:
            raise OSError(f"local file shorter than {end} bytes (at {pos})")
        view = memoryview(piece)
        while view:
            n = os.write(fd_out, view)
            view = view[n:]
        pos += len(piece)


class NoReplica:
    """The replicator's methods doing nothing (no shared directory set)."""

    def note_run(self, run: _Run, *, ended: bool = False) -> None:
        pass

    def remove_run(self, row: Any, own_rig_id: str) -> None:
        pass

    def replace(self, path: Path) -> None:
        pass

    def close(self, timeout_s: float = 30.0) -> None:
        pass


def attach_shared(
    db: Any, data_dir: Path, shared_dir: Path | None, rig_id: str
) -> tuple[RunFiles, Replicator | NoReplica]:
    """The recorder's file locator (also set on ``db`` for the cycles) and its replicator,
    which first notes every local run file (completing copies a crash or an outage cut
    short); a :class:`NoReplica` without a shared directory."""
    files = db.files = RunFiles(data_dir, shared_dir)
    if shared_dir is None:
        return files, NoReplica()
    if not rig_id:
        raise ValueError("a shared data directory needs the rig's id (HFRR_RIG_ID)")
    replica = Replicator(data_dir, shared_dir, rig_id)
    runs = Path(data_dir) / "runs"
    replica.catch_up(p for p in runs.glob("*.hfrr*") if p.is_file() and _copied_kind(p))
    return files, replica


def _copied_kind(p: Path) -> bool:
    """Run files that are copied: raw, slow, cycles files and SHA-256 sidecars (not the
    probe, nor retention's temporary files)."""
    return not p.name.startswith(".") and p.name.endswith((".hfrr", ".sha256"))


class RunFiles:
    """Where a run's files are read from: the local data directory, else the lab's shared
    copy of the rig that made the run (``<shared>/<rig_id>/``)."""

    def __init__(self, data_dir: Path, shared_dir: Path | None) -> None:
        self.data_dir = Path(data_dir)
        self.shared_dir = Path(shared_dir) if shared_dir is not None else None

    def path(self, rig_id: str | None, rel: str) -> Path:
        """The file ``rel`` of a run of ``rig_id``: local if it is here, else the shared
        copy if there is one, else the local path (which does not exist)."""
        local = self.data_dir / rel
        if local.exists() or self.shared_dir is None or not rig_id:
            return local
        shared = replica_root(self.shared_dir, rig_id) / rel
        return shared if shared.exists() else local

    def local(self, row: Any) -> list[Path]:
        """The run's files in the local data directory (whether they exist or not)."""
        rels = (row.raw_path, row.slow_path, row.cycles_path)
        return [self.data_dir / rel for rel in rels if rel is not None]

    def base(self, row: object) -> Path:
        """The directory a run's relative paths (``raw_path``, ``slow_path``,
        ``cycles_path``) are read against: the data directory when any of its files is
        here, else the shared copy of its rig when that has one."""
        names = ("raw_path", "cycles_path", "slow_path")
        rels: list[str] = [r for n in names if (r := getattr(row, n, None))]
        if self.shared_dir is None or any((self.data_dir / r).exists() for r in rels):
            return self.data_dir
        rig_id = getattr(row, "rig_id", None)
        if rig_id:
            root = replica_root(self.shared_dir, rig_id)
            if any((root / r).exists() for r in rels):
                return root
        return self.data_dir
