"""Load the run path's compiled code before the first run of the process drives the rig.

numba loads a compiled function (from its on-disk cache, or by compiling it) at the
function's first call, and the first such load in a process also builds numba's typing and
lowering tables: about a second, most of it with the GIL held. Left to the first run, that
second fell on the rig worker (the cycle analyzer's and the interlocks' kernels) and the
recorder (the raw file's encoders) while the DSP was streaming: the link's reader thread got
no GIL, the DSP's 155 ms page buffer overflowed, and the run tripped ``link_errors`` on a
loaded machine (seen in CI, docs/dsp-protocol.md 15.1). :func:`warm_up` runs that code once
on a synthetic block when the rig worker starts, before the rig is connected and before the
server answers requests (:meth:`RigService.start_worker`): on a fresh install it compiles
for seconds, and done at the first START instead it kept the worker from polling the rig
(the simulated rig's last sample then looked older than ``link_timeout_s``: ``link_lost``
at arming) and from answering the START in time (HTTP 504).

:func:`freeze_heap` then takes what start-up loaded (modules, numba's tables, the app) out of
the cyclic garbage collector's reach (``gc.freeze``). A full collection holds the GIL while it
walks every tracked object: with the ~185,000 of a started server it took 60-100 ms
(``bench/gc_pause.py``: 9 such collections in 20 s of a ``--speed max`` test, up to 97 ms),
long enough, with the rest of a loaded machine's delays, to overflow the DSP's page buffer.
Frozen objects are never collected, so only what exists at start-up is frozen.
"""

from __future__ import annotations

import gc
import logging
import math
import threading
import time

import numpy as np

from server.devices.rig import SAMPLE_COLUMNS, SampleBlock
from server.runs.cycles import CycleAnalyzer
from server.runs.interlocks import Interlocks
from server.spec import TestSpec
from server.storage import rawfile

log = logging.getLogger("hfrr.worker")

#: Sample period of the synthetic block, s (the argument types matter, not the values).
_PERIOD_S = 1e-4

_lock = threading.Lock()
_done = False
_frozen = False


def synthetic_block(spec: TestSpec, cycles: int = 3) -> SampleBlock:
    """``cycles`` periods of the spec's drive as a rig delivers them: every SAMPLE_COLUMNS
    column a fresh C-contiguous float64 array (SI)."""
    n = max(8, round(cycles / (spec.frequency_hz * _PERIOD_S)))
    t = np.arange(n) * _PERIOD_S
    a_m = spec.amplitude_um * 1e-6
    x = a_m * np.sin(2.0 * math.pi * spec.frequency_hz * t)
    values = {
        "t_s": t,
        "position_m": x,
        "voltage_v": 5.0 * np.cos(2.0 * math.pi * spec.frequency_hz * t),
        "friction_n": 0.1 * np.sign(np.cos(2.0 * math.pi * spec.frequency_hz * t)),
        "normal_force_n": np.full(n, spec.normal_force_n),
        "amplitude_m": np.full(n, a_m),
        "offset_m": np.zeros(n),
        "target_m": np.full(n, a_m),
        "contact_potential_v": np.full(n, 0.01),
    }
    return SampleBlock(first_index=0, columns={c: values[c] for c in SAMPLE_COLUMNS})


def warm_up(spec: TestSpec, bus_voltage_v: float) -> float | None:
    """Run the cycle analyzer, the interlocks and the raw file's chunk codec once on a
    synthetic block of ``spec`` (nothing is stored or published); the seconds it took, or
    None when an earlier call of this process did it."""
    global _done
    with _lock:
        if _done:
            return None
        t0 = time.perf_counter()
        block = synthetic_block(spec)
        CycleAnalyzer(spec.frequency_hz, _PERIOD_S, 0.0).feed(block)
        Interlocks(spec, bus_voltage_v=bus_voltage_v, t_start_s=0.0).check(block)
        rawfile.warm_up()
        _done = True
        took = time.perf_counter() - t0
    log.info("run path's compiled code loaded in %.2f s (before the rig is connected)", took)
    return took


def freeze_heap() -> None:
    """Collect once, then freeze every object the process holds (``gc.freeze``): later
    collections walk only what is made afterwards. Once per process."""
    global _frozen
    with _lock:
        if _frozen:
            return
        t0 = time.perf_counter()
        gc.collect()
        gc.freeze()
        _frozen = True
    log.info(
        "start-up heap frozen: %d objects out of the GC's walks (%.2f s)",
        gc.get_freeze_count(),
        time.perf_counter() - t0,
    )
