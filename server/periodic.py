"""A daemon thread repeating one step until it is stopped (the lab status publisher, the raw
retention task)."""

from __future__ import annotations

import threading
from collections.abc import Callable


class Periodic:
    """Calls ``step()`` on a daemon thread named ``name`` and waits ``every_s`` (s) after each
    call, until :meth:`stop`. ``step`` handles its own errors; it may look at ``stopping`` to
    end a long step early."""

    def __init__(self, name: str, step: Callable[[], None], every_s: float) -> None:
        self.step = step
        self.every_s = every_s
        self.stopping = threading.Event()
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout_s: float) -> None:
        """End the loop, waiting up to ``timeout_s`` (s) for a step under way."""
        self.stopping.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)

    def _loop(self) -> None:
        while not self.stopping.is_set():
            self.step()
            self.stopping.wait(self.every_s)
