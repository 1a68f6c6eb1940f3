"""The simulated rig's pace: after a test at ``--speed max`` it streams at rest again at once."""

from __future__ import annotations

from server.devices.sim.options import SimulationOptions
from server.devices.sim.simulated_rig import SimulatedRig
from server.params import CONTROL_PERIOD_S
from server.spec import TestSpec

#: DAC at 50 Hz / 200 um, 2 N, in the reference-high fluid heated to 60 degC.
HEATED = TestSpec(
    controller="dac",
    frequency_hz=50,
    amplitude_um=200,
    ramp_s=0.3,
    normal_force_n=2.0,
    fluid_temperature_c=60.0,
    fluid="reference-high",
    simulation=SimulationOptions(seed=1),
).drive_config()


def _polled(rig: SimulatedRig) -> float:
    block = rig.poll(1.0)
    assert block is not None
    return block.n * CONTROL_PERIOD_S


def test_stopping_during_heating_at_speed_max_streams_at_rest_again() -> None:
    rig = SimulatedRig(speed=None)
    rig.connect()
    try:
        rig.configure(HEATED)
        rig.start()  # heating, coil undriven: the plant runs as fast as it can
        simulated = sum(_polled(rig) for _ in range(20))
        assert simulated >= 5.0  # seconds of heating, far ahead of the wall clock
        rig.stop()  # an abort during the heating phase
        # idle, it streams at wall-clock pace from now: a block within a fraction of a second,
        # not once the wall clock has caught up with the seconds simulated while heating
        assert rig.poll(0.5) is not None
        age = rig.health().last_sample_age_s
        assert age is not None and age < 0.5
    finally:
        rig.close()
