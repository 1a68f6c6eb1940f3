"""Which of a run's DSP pages come before the drive (``SampleBlock.before_drive``).

In a run configured with ``CENTRE`` the DSP answers START_MOTION with its ACK, then sends the
partial page at rest it was filling, then CENTRING (the move starts). A host that takes its
queued pages between the ACK and that CENTRING used to hand the rest page out as the run's
first driven block: the run's clock started there, its first cycle was the plate at rest
off centre (-688.5 um in a CI dry run of ``test_centring``) and the move's time counted as
test time. Without ``CENTRE`` the drive starts at START_MOTION, in the middle of the page
being filled: the host counted the 6-10 ms at rest before it as test time, until the page is
cut at the tick SLOW names. The pages here are real protocol messages fed to the driver's
own PageStream.
"""

from __future__ import annotations

import numpy as np

from server.devices.dsp.blocks import PageStream, StreamLimits
from server.devices.dsp.protocol import (
    MOTION_NOT_STARTED,
    Centring,
    CentringResult,
    ConfigFlags,
    Configure,
    ControllerCode,
    Samples,
    Slow,
)
from server.devices.rig import SampleBlock

PAGE = 40
#: -688.5 um off centre (0.5 um counts), where a travel trip leaves the plate
REST_COUNTS = -1377


def page(first: int, counts: int = REST_COUNTS) -> Samples:
    z = np.zeros(PAGE)
    return Samples.from_arrays(
        first,
        1,
        position_counts=np.full(PAGE, counts),
        voltage_v=z,
        friction_n=z,
        normal_force_n=np.full(PAGE, 6.0),
        amplitude_m=z,
    )


def stream(flags: ConfigFlags) -> PageStream:
    s = PageStream(StreamLimits())
    config = Configure(
        controller=ControllerCode.DAC, frequency_hz=50.0, amplitude_m=200e-6, flags=flags
    )
    s.begin(config, 10_000.0, 0)
    return s


def take(s: PageStream) -> SampleBlock:
    block = s.take_block()
    assert block is not None
    return block


def moving(start: int) -> Centring:
    return Centring(start, MOTION_NOT_STARTED, -688.5e-6, -688.5e-6, 0.0, CentringResult.MOVING)


def ended(start: int, drive: int) -> Centring:
    return Centring(start, drive, -688.5e-6, 1e-6, 0.06, CentringResult.CENTRED, 1)


def slow(index: int, motion_start_index: int = MOTION_NOT_STARTED) -> Slow:
    return Slow(index, 25.0, 0.0, 22.0, 45.0, motion_start_index)


def test_a_rest_page_between_the_motion_ack_and_the_first_centring_is_not_driven() -> None:
    s = stream(ConfigFlags.ANTIWINDUP | ConfigFlags.CENTRE)
    s.add(page(0), 0.0, 0)
    s.motion_acked()
    rest = take(s)  # taken before CENTRING arrived
    assert rest.before_drive and rest.n == PAGE
    s.add_centring(moving(PAGE))
    s.add(page(PAGE), 0.0, 0)
    assert take(s).before_drive
    s.add_centring(ended(PAGE, 2 * PAGE))
    s.add(page(2 * PAGE, counts=2), 0.0, 0)
    drive = take(s)
    assert not drive.before_drive and drive.centred["start_offset_um"] == -688.5
    assert s.motion_t_s == 2 * PAGE / 10_000.0


def test_without_centre_the_page_is_cut_where_slow_says_the_drive_began() -> None:
    plain = stream(ConfigFlags.ANTIWINDUP)
    plain.add(page(0), 0.0, 0)
    plain.motion_acked()
    assert plain.take_block() is None  # waits for the SLOW that names the drive's tick
    drive_at = PAGE + 25  # in the middle of the second page, as a DSP starts it
    plain.add_slow(slow(drive_at, motion_start_index=drive_at))
    plain.add(page(PAGE), 0.0, 0)
    plain.add(page(2 * PAGE, counts=2), 0.0, 0)
    rest = take(plain)
    assert rest.before_drive and rest.n == drive_at
    driven = take(plain)
    assert not driven.before_drive and driven.n == 3 * PAGE - drive_at
    assert driven.columns["t_s"][0] == plain.motion_t_s == drive_at / 10_000.0
    assert rest.columns["target_m"][-1] == 0.0 < driven.columns["target_m"][0]
    heated = stream(ConfigFlags.CENTRE | ConfigFlags.HEATER)
    heated.add(page(0), 0.0, 0)
    assert not take(heated).before_drive  # heating: START_MOTION not sent yet


def test_without_a_slow_naming_the_drive_the_pages_count_as_driven_after_the_wait() -> None:
    s = PageStream(StreamLimits(drive_wait_s=0.0))
    s.begin(Configure(controller=ControllerCode.DAC, frequency_hz=50.0), 10_000.0, 0)
    s.add(page(0), 0.0, 0)
    s.motion_acked()
    assert not take(s).before_drive  # as before the cut: the run's clock starts here
    waiting = stream(ConfigFlags.ANTIWINDUP)
    waiting.motion_acked()
    waiting.add(page(0), 0.0, 0)
    waiting.set_trip("link_errors", {})
    tripped = take(waiting)  # a trip does not wait
    assert tripped.trip == "link_errors" and tripped.n == PAGE


def test_a_lost_centring_end_gives_way_to_the_slow_motion_start() -> None:
    s = stream(ConfigFlags.CENTRE)
    s.motion_acked()
    s.add_centring(moving(0))
    s.add(page(0), 0.0, 0)
    assert take(s).before_drive
    # the ended CENTRING never arrives; SLOW names the drive's first tick
    s.add_slow(slow(2 * PAGE, motion_start_index=PAGE))
    s.add(page(PAGE, counts=2), 0.0, 0)
    assert not take(s).before_drive
