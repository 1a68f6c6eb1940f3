"""Why a run command is refused."""

from __future__ import annotations


class Busy(RuntimeError):
    """A test is already running."""


class Latched(RuntimeError):
    """A trip is latched; acknowledge it first."""


class StorageError(RuntimeError):
    """The run log refuses a start (too little disk, database down); nothing starts."""


class Unanswered(RuntimeError):
    """The control worker did not answer a command within its caller's timeout. Unless the
    message says the worker had taken it, the command was withdrawn and never runs."""
