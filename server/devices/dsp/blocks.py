"""SAMPLES and SLOW of one run -> :class:`SampleBlock` s (SI columns), for ``SerialDspRig``.

Columns: ``position_m`` = counts x 0.5 um; ``t_s`` = (k_base + index) / sample rate, where
``index`` is the DSP's sample index since START and ``k_base`` the host clock at the START's
ACK, in ticks since ``connect`` (so ``t_s`` never runs backwards across runs). The protocol
carries neither the offset nor the target: ``target_m`` is the configured amplitude times the
controllers' own soft-start law (:func:`server.controllers.ramp.ramp_fraction`, which the
kernel compiles) from the motion start (SLOW ``motion_start_index``; 0 before it), evaluated on
the float32 values sent; ``offset_m`` is the mean position over the last drive period (the
DSP's rectangular-window DC estimate); ``contact_potential_v`` is the record's, V.

SLOW messages (10 Hz) become ``SampleBlock.slow`` rows (``SLOW_COLUMNS``, ``t_s`` on the same
clock as the samples); a row rides on the first block whose last sample is at or after it,
and every row still waiting rides on the block that carries a trip (the reading that tripped).

From START_MOTION's ACK on, the ticks before the drive's first (the ended CENTRING's
``drive_index`` in a run configured with ``ConfigFlags.CENTRE``, else SLOW's
``motion_start_index``) go out on blocks with ``SampleBlock.before_drive`` set: the centring
move's, and those at rest still in flight. A block never mixes them with driven ticks; the
page that holds the drive's first tick is cut there. Without CENTRE the DSP names that tick
in a SLOW sent in START_MOTION's own tick (docs/dsp-protocol.md 8.5a); pages wait for it, at
most ``StreamLimits.drive_wait_s``. The centring move's result rides as
``SampleBlock.centred`` on the block that reaches its end (or the next one).

A jump in the sample index ends a block; the next starts after it, and the loss is counted.
Nothing is held back: a trip with no page left to carry it goes out on a block of zero rows,
which the run worker (``server.runs.manager``) takes as "tripped, no samples".
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

from server.controllers.ramp import ramp_fraction
from server.devices.dsp.protocol import (
    MAX_SAMPLES_PER_PAGE,
    MOTION_NOT_STARTED,
    POSITION_COUNT_M,
    Centring,
    ConfigFlags,
    Configure,
    SampleArray,
    Samples,
    Slow,
    Trip,
)
from server.devices.rig import SAMPLE_COLUMNS, SLOW_COLUMNS, SampleBlock

Floats = npt.NDArray[np.float64]

#: STATUS trip bits -> the trip reasons the server uses (lowest set bit wins).
TRIP_REASONS: Final = (
    (Trip.TRAVEL, "travel"),
    (Trip.OVERVOLTAGE, "overvoltage"),
    (Trip.HEARTBEAT_LOST, "heartbeat_lost"),
    (Trip.AMPLITUDE_BAND, "amplitude_band"),
    (Trip.INTERNAL, "dsp_internal"),
    (Trip.OVER_TEMPERATURE, "over_temperature"),
    (Trip.HEATER_FAULT, "heater_fault"),
    (Trip.TEMPERATURE_SENSOR, "temperature_sensor"),
)


def trip_reason(mask: Trip) -> str:
    """Trip reason of a STATUS ``trip_mask`` (its lowest defined bit), e.g. ``travel``."""
    for bit, name in TRIP_REASONS:
        if mask & bit:
            return name
    return "dsp_trip"


@dataclass(frozen=True)
class PendingTrip:
    """A rig-side trip waiting for the next block: reason and the values that explain it."""

    reason: str
    values: dict[str, float]


@dataclass
class _Page:
    """One received SAMPLES page and the host clock when it arrived (monotonic s)."""

    samples: Samples
    received: float


class OffsetEstimator:
    """Causal mean of the position over the last drive period (the DC estimate), m.

    ``window`` is the number of records per period; the history is reset at each START and
    after a gap, so the first period averages what has arrived so far.
    """

    def __init__(self, window: int) -> None:
        self.window = max(1, window)
        self._hist: Floats = np.zeros(0)

    def reset(self) -> None:
        self._hist = np.zeros(0)

    def update(self, x: Floats) -> Floats:
        ext = np.concatenate((self._hist, x))
        csum = np.concatenate(([0.0], np.cumsum(ext)))
        ends = np.arange(self._hist.size + 1, ext.size + 1)
        starts = np.maximum(0, ends - self.window)
        out = (csum[ends] - csum[starts]) / (ends - starts)
        self._hist = ext[-(self.window - 1) :] if self.window > 1 else np.zeros(0)
        return np.asarray(out, dtype=np.float64)


def target_m(config: Configure | None, t_motion_s: Floats) -> Floats:
    """Target amplitude at each time since the motion start (s; negative: before it, target
    0), m: the DSP controller's soft start."""
    if config is None:
        return np.zeros(t_motion_s.shape[0])
    amp, ramp = float(config.amplitude_m), float(config.ramp_s)
    if t_motion_s.shape[0] and ramp_fraction(float(t_motion_s[0]), ramp) >= 1.0:
        return np.full(t_motion_s.shape[0], amp)  # the law is non-decreasing: the ramp is over
    factors = np.fromiter((ramp_fraction(t, ramp) for t in t_motion_s.tolist()), np.float64)
    return np.where(t_motion_s >= 0.0, amp * factors, 0.0)


@dataclass(frozen=True)
class StreamLimits:
    """Limits of a streaming run (docs/dsp-protocol.md 15.1).

    ``stream_timeout_s``: a running test that gets no SAMPLES page for that long (a link so
    corrupted that no page survives, say) is stopped by the driver itself and trips
    ``link_lost`` -- a backstop behind the server's own ``limits.link_timeout_s``;
    ``max_queued_pages``: queue bound (the oldest page goes when it is full; 400 = 2 s at
    10 kHz); ``max_block_pages``: most pages in one block; ``max_loss_fraction``: a run trips
    ``link_errors`` when more than this fraction of the samples of the last second were lost;
    ``drive_wait_s``: after START_MOTION's ACK (no CENTRE), how long pages wait for the SLOW
    that names the drive's first tick; without it they then count as driven, as they come.
    """

    stream_timeout_s: float = 2.0
    max_queued_pages: int = 400
    max_block_pages: int = 40
    max_loss_fraction: float = 0.05
    drive_wait_s: float = 0.3


class PageStream:
    """The pages of the current run, in order, and the blocks they make. Not thread-safe:
    ``SerialDspRig`` calls it with its lock held."""

    def __init__(self, limits: StreamLimits) -> None:
        self.limits = limits
        self.config: Configure | None = None
        self.rate_hz = 10_000.0
        self.trip: PendingTrip | None = None
        self.samples_lost = self.pages_dropped = self.samples = self.blocks = 0
        self.lag_s = 0.0
        self._pages: deque[_Page] = deque()
        self._k_base = 0
        self._k_next = 0
        self._expect: int | None = None
        self._loss: deque[tuple[float, int, int]] = deque()
        self._loss_tripped = False
        self._offset = OffsetEstimator(1)
        self._offset_next: int | None = None
        self._slow: deque[Slow] = deque(maxlen=600)
        self.motion_index: int | None = None  # DSP tick of the motion start in this run
        self.slow_rows = 0
        #: the centring move of this run: its last CENTRING message and its result not yet
        #: handed out on a block
        self._centring: Centring | None = None
        self._centred: dict[str, float] = {}
        #: START_MOTION took effect: every tick before the drive's is the move's or at rest,
        #: even before the CENTRING or SLOW that names the drive's tick has arrived
        self._before_drive = False
        #: (no CENTRE) pages wait for the drive's tick until this monotonic time
        self._drive_wait_until: float | None = None
        #: the page holding the drive's first tick may still need cutting there
        self._cut_pending = False

    @property
    def queued(self) -> int:
        """Pages waiting."""
        return len(self._pages)

    @property
    def decimation(self) -> int:
        return self.config.decimation if self.config is not None else 1

    def reset_clock(self) -> None:
        """A new link: tick counting restarts at 0, counters are zeroed."""
        self._k_next = 0
        self.samples_lost = self.pages_dropped = 0

    def begin(self, config: Configure | None, rate_hz: float, clock_ticks: int) -> None:
        """A run starts (its START was acknowledged) at host tick ``clock_ticks``."""
        self.config = config
        self.rate_hz = rate_hz
        self._k_base = max(self._k_next, clock_ticks)
        self._expect = 0
        self._pages.clear()
        self.trip = None
        self._loss.clear()
        self._loss_tripped = False
        freq = config.frequency_hz if config is not None else 50.0
        self._offset = OffsetEstimator(round(rate_hz / freq / self.decimation))
        self._offset_next = None
        self._slow.clear()
        self.motion_index = None
        self._centring = None
        self._centred = {}
        self._before_drive = False
        self._drive_wait_until = None
        self._cut_pending = False

    def add_slow(self, msg: Slow) -> None:
        """Queue a SLOW message of the run (rides on the block that reaches its tick)."""
        if msg.motion_started and self.motion_index is None:
            self.motion_index = msg.motion_start_index
        self._slow.append(msg)

    def motion_acked(self) -> None:
        """START_MOTION was acknowledged. Pages at rest sent before the drive (the partial
        page before a centring move or before the drive) may reach the host after the ACK
        and must not start the run's clock. With ``CENTRE`` the CENTRING messages say which
        ticks are the move's; without it the pages wait for the SLOW that names the drive's
        tick (:meth:`take_block`)."""
        self._before_drive = self._cut_pending = True
        c = self.config
        if c is None or not c.flags & ConfigFlags.CENTRE:
            self._drive_wait_until = time.monotonic() + self.limits.drive_wait_s

    def add_centring(self, msg: Centring) -> None:
        """The centring move started or ended; an ended move sets the motion start."""
        self._centring = msg
        self._before_drive = True
        if msg.ended:
            if self.motion_index is None:
                self.motion_index = msg.drive_index
            self._centred = {
                "duration_s": round(msg.duration_s(self.rate_hz), 4),
                "offset_um": round(msg.offset_m * 1e6, 2),
                "start_offset_um": round(msg.start_offset_m * 1e6, 2),
                "centred": 1.0 if msg.centred else 0.0,
                "holding_v": round(msg.holding_v, 4),
                "relax_bursts": float(msg.bursts),
            }

    def _drive_index(self) -> int | None:
        """The drive's first tick: the ended CENTRING's ``drive_index``, else SLOW's
        ``motion_start_index`` (should that CENTRING be lost); None while unknown."""
        m = self._centring
        return m.drive_index if m is not None and m.ended else self.motion_index

    def _is_before_drive(self, index: int) -> bool:
        """DSP tick ``index`` comes before the drive, once START_MOTION took effect: the
        centring move's, or one at rest still on its way (unknown drive: before it).
        Neither may start the run's clock."""
        if not self._before_drive:
            return False
        drive = self._drive_index()
        return drive is None or index < drive

    def _waiting_for_drive(self) -> bool:
        """(no CENTRE) START_MOTION was acknowledged but no SLOW has named the drive's tick
        yet: the pages wait, unless a trip is pending or ``drive_wait_s`` has passed (then
        they count as driven from now on, as a DSP that never names the tick needs)."""
        if self._drive_wait_until is None:
            return False
        if self.motion_index is None:
            if self.trip is None and time.monotonic() < self._drive_wait_until:
                return True
            self._before_drive = self._cut_pending = False
        self._drive_wait_until = None
        return False

    def _cut_at_drive(self) -> None:
        """Cut the queued page that holds the drive's first tick there (once per run)."""
        drive = self._drive_index() if self._cut_pending else None
        if drive is None:
            return
        for i, entry in enumerate(self._pages):
            page = entry.samples
            if page.next_sample_index <= drive:
                continue
            self._cut_pending = False
            k = -(-(drive - page.first_sample_index) // page.decimation)  # records before it
            if 0 < k < page.records.shape[0]:
                dec = page.decimation
                self._pages[i] = _Page(
                    Samples(page.first_sample_index, dec, page.records[:k]), entry.received
                )
                self._pages.insert(
                    i + 1,
                    _Page(
                        Samples(page.first_sample_index + k * dec, dec, page.records[k:]),
                        entry.received,
                    ),
                )
            return

    def _take_centred(self, before: bool, next_index: int) -> dict[str, float]:
        """The move's result, once: on its last block before the drive or the first after."""
        m = self._centring
        if not self._centred or m is None or (before and next_index < m.drive_index):
            return {}
        out, self._centred = self._centred, {}
        return out

    @property
    def motion_t_s(self) -> float | None:
        """Rig time ``t_s`` of the motion start of this run (None before it), s."""
        if self.motion_index is None:
            return None
        return (self._k_base + self.motion_index) / self.rate_hz

    def _take_slow(self, last_index: int | None) -> dict[str, npt.NDArray[np.float64]]:
        """SLOW rows up to DSP tick ``last_index`` (all when None) as SLOW_COLUMNS."""
        rows: list[Slow] = []
        while self._slow and (last_index is None or self._slow[0].sample_index <= last_index):
            rows.append(self._slow.popleft())
        self.slow_rows += len(rows)
        ticks = np.array([self._k_base + m.sample_index for m in rows], dtype=np.float64)
        cols = {"t_s": ticks / self.rate_hz}
        for name in SLOW_COLUMNS[1:]:
            cols[name] = np.array([getattr(m, name) for m in rows], dtype=np.float64)
        return cols

    def set_trip(self, reason: str, values: dict[str, float]) -> bool:
        """Latch a trip for the next block (the first one wins); True if this one was latched."""
        if self.trip is not None:
            return False
        self.trip = PendingTrip(reason, values)
        return True

    def add(self, page: Samples, now: float, crc_errors: int) -> None:
        """Queue a page of the run; count what is missing before it and check the loss."""
        lost = 0
        if self._expect is not None and page.first_sample_index != self._expect:
            lost = max(0, (page.first_sample_index - self._expect) // max(1, page.decimation))
            self.samples_lost += lost
        self._expect = page.next_sample_index
        if len(self._pages) >= self.limits.max_queued_pages:
            dropped = self._pages.popleft()
            self.pages_dropped += 1
            self.samples_lost += dropped.samples.count
        self._pages.append(_Page(page, now))
        self._check_loss(now, lost, page.count, crc_errors)

    def _check_loss(self, now: float, lost: int, received: int, crc_errors: int) -> None:
        """Trip ``link_errors`` when the loss over the last second exceeds the limit."""
        self._loss.append((now, lost, received))
        while self._loss and self._loss[0][0] < now - 1.0:
            self._loss.popleft()
        n_lost = sum(e[1] for e in self._loss)
        # at least one second of samples, so that one lost page early in a run is not 5 %
        n_all = max(n_lost + sum(e[2] for e in self._loss), self.rate_hz / self.decimation)
        if (
            not self._loss_tripped
            and n_lost >= MAX_SAMPLES_PER_PAGE
            and n_lost > self.limits.max_loss_fraction * n_all
        ):
            self._loss_tripped = True
            self.set_trip(
                "link_errors",
                {
                    "lost_fraction": round(n_lost / n_all, 4),
                    "samples_lost": float(n_lost),
                    "crc_errors": float(crc_errors),
                },
            )

    def take_block(self) -> SampleBlock | None:
        """Consecutive queued pages as one block (with the pending trip once the queue is
        empty), a zero-row block for a trip alone, or None when there is nothing (or the
        pages wait for the drive's tick)."""
        if self._waiting_for_drive():
            return None
        self._cut_at_drive()
        pages: list[Samples] = []
        expected: int | None = None
        before = bool(self._pages) and self._is_before_drive(
            self._pages[0].samples.first_sample_index
        )
        while self._pages and len(pages) < self.limits.max_block_pages:
            page = self._pages[0].samples
            if expected is not None and page.first_sample_index != expected:
                break  # a gap ends the block; the next starts after it
            if self._is_before_drive(page.first_sample_index) != before:
                break  # ticks before the drive and the drive's go on separate blocks
            self.lag_s = time.monotonic() - self._pages[0].received
            self._pages.popleft()
            pages.append(page)
            expected = page.next_sample_index
        trip = self.trip if not self._pages else None
        if not pages and trip is None:
            return None
        self.trip = None if trip is not None else self.trip
        if not pages:
            return self._empty_block(trip)
        records = np.concatenate([p.records for p in pages]) if len(pages) > 1 else pages[0].records
        first, dec = pages[0].first_sample_index, pages[-1].decimation
        index = first + dec * np.arange(records.shape[0], dtype=np.int64)
        block = self._block(index, records, trip)
        block.before_drive = before
        block.centred = self._take_centred(before, int(index[-1]) + dec)
        return block

    def _empty_block(self, trip: PendingTrip | None) -> SampleBlock:
        self.blocks += 1
        m = self._centring
        return SampleBlock(
            before_drive=m is not None and m.drive_index == MOTION_NOT_STARTED,
            first_index=self._k_next,
            columns={name: np.zeros(0) for name in SAMPLE_COLUMNS},
            trip=trip.reason if trip is not None else None,
            trip_values=dict(trip.values) if trip is not None else {},
            slow=self._take_slow(None),
        )

    def _block(
        self, index: npt.NDArray[np.int64], rec: SampleArray, trip: PendingTrip | None
    ) -> SampleBlock:
        ticks = self._k_base + index
        self._k_next = max(self._k_next, int(ticks[-1]) + 1)
        pos = rec["position_counts"].astype(np.float64) * POSITION_COUNT_M
        if self._offset_next is not None and int(index[0]) != self._offset_next:
            self._offset.reset()  # a gap: average only what follows it
        self._offset_next = int(index[-1]) + self.decimation
        self.samples += int(index.shape[0])
        self.blocks += 1
        motion = self.motion_index if self.motion_index is not None else int(index[-1]) + 1
        t_motion_s = (index - motion).astype(np.float64) / self.rate_hz
        return SampleBlock(
            first_index=int(ticks[0]),
            columns={
                "t_s": ticks.astype(np.float64) / self.rate_hz,
                "position_m": pos,
                "voltage_v": rec["voltage_v"].astype(np.float64),
                "friction_n": rec["friction_n"].astype(np.float64),
                "normal_force_n": rec["normal_force_n"].astype(np.float64),
                "amplitude_m": rec["amplitude_m"].astype(np.float64),
                "offset_m": self._offset.update(pos),
                "target_m": target_m(self.config, t_motion_s),
                "contact_potential_v": rec["contact_potential_v"].astype(np.float64),
            },
            trip=trip.reason if trip is not None else None,
            trip_values=dict(trip.values) if trip is not None else {},
            slow=self._take_slow(None if trip is not None else int(index[-1])),
        )
