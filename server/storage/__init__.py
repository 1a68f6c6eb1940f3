"""The run log: every run kept in a database, its raw samples in a crash-safe file.

* :mod:`server.storage.rawfile`: the append-only raw sample file (one per run, chunked, CRC'd).
* :mod:`server.storage.schema` and :mod:`server.storage.migrations`: the database (SQLAlchemy
  Core, SQLite by default) and its versioned schema.
* :mod:`server.storage.db`: queries on the run database.
* :mod:`server.storage.csvfmt` and :mod:`server.storage.export`: CSV / JSON exports.
* :mod:`server.storage.recorder`: the ``RunRecorder`` the control worker writes to (a writer
  thread fed by a queue, so the worker never waits on a disk).

See ``docs/storage.md`` for the format, crash safety, sizes and speeds.
"""
