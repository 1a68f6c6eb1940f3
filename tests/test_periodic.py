"""server/periodic.py: the step repeats on its own named thread until stop."""

from __future__ import annotations

import threading

from server.periodic import Periodic
from tests.conftest import wait_for


def test_the_step_repeats_until_stop_and_stop_waits_for_it() -> None:
    calls: list[str] = []
    p = Periodic("hfrr-test", lambda: calls.append(threading.current_thread().name), 0.001)
    p.start()
    wait_for(lambda: len(calls) >= 3)
    p.stop(5.0)
    n = len(calls)
    assert set(calls) == {"hfrr-test"} and p.stopping.is_set()
    assert not any(t.name == "hfrr-test" for t in threading.enumerate())
    assert len(calls) == n  # nothing after stop returned


def test_stop_before_start_is_harmless() -> None:
    p = Periodic("hfrr-test-idle", lambda: None, 60.0)
    p.stop(0.1)
    assert p.stopping.is_set()
