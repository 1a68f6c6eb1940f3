"""``hfrr dsp-emulator``: open a transport, run :class:`DspEmulator` on it until a signal.

Options: docs/dsp-protocol.md, "DSP emulator". The first stdout line names the port (``PTY
/dev/pts/5``, ``LISTEN socket://127.0.0.1:7001`` or ``SERIAL <url>``).
"""

from __future__ import annotations

import argparse
import math
import signal
import sys

import serial

from server.devices.dsp.protocol import DEFAULT_BAUD, PROTOCOL_VERSION, Capability
from server.devices.dsp.transports import (
    PtyTransport,
    SerialTransport,
    TcpServerTransport,
    Transport,
)
from server.devices.sim.thermal import ThermalFault
from server.fluids import UnknownFluidError, get_fluid


def _fraction(text: str) -> float:
    v = float(text)
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"{text} is not a fraction in [0, 1]")
    return v


def _nonneg(text: str) -> float:
    v = float(text)
    if not v >= 0.0:
        raise argparse.ArgumentTypeError(f"{text} must be >= 0")
    return v


def _speed(text: str) -> float | None:
    if text == "max":
        return None
    v = float(text)
    if not 1.0 <= v <= 10_000.0:
        raise argparse.ArgumentTypeError(f"{text} is not 'max' or a factor in [1, 10000]")
    return v


_THERMAL_FAULTS = ("none", "heater-stuck-on", "heater-open", "sensor-open", "sensor-stuck")


def configure_parser(p: argparse.ArgumentParser) -> None:
    """Options of ``hfrr dsp-emulator`` (see docs/dsp-protocol.md, "Serial rig")."""
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument(
        "--pty",
        action="store_true",
        help="open a pseudo-terminal; its path is the first stdout line: 'PTY /dev/pts/N'",
    )
    where.add_argument(
        "--url",
        help="socket://HOST:PORT listens there for one host at a time (port 0: any, printed "
        "as 'LISTEN socket://HOST:PORT'); any other pyserial URL or device is opened as is",
    )
    p.add_argument(
        "--baud", type=int, default=DEFAULT_BAUD, help="UART rate; output paced at baud/10 B/s"
    )
    p.add_argument(
        "--heartbeat-timeout-ms",
        type=int,
        default=None,
        help="watchdog timeout, ms (default: the one in CONFIGURE)",
    )
    p.add_argument("--normal-force-n", type=float, default=6.0, help="dead-weight load, N")
    p.add_argument("--firmware-id", default=None, help="id in HELLO (default: the emulator's)")
    b = p.add_argument_group("simulated bench (the simulated rig's SimulationOptions)")
    b.add_argument("--fluid", default=None, help="simulated fluid (hfrr fluids); none: lumped")
    b.add_argument("--sim-seed", type=int, default=0, help="seed of bath, film and lab air")
    b.add_argument(
        "--speed",
        type=_speed,
        default=1.0,
        help="simulated s per wall s while a test streams (idle: real time); 'max': as fast "
        "as the link takes the pages (use a decimation on the host)",
    )
    f = p.add_argument_group("fault injection (times are s after the first START)")
    f.add_argument(
        "--corrupt-fraction", type=_fraction, default=0.0, help="fraction of bytes sent corrupted"
    )
    f.add_argument(
        "--drop-fraction", type=_fraction, default=0.0, help="fraction of frames sent lost"
    )
    f.add_argument("--stall-after-s", type=_nonneg, default=None, help="freeze the emulator then")
    f.add_argument("--stall-for-s", type=_nonneg, default=1.0, help="... for this long, s")
    f.add_argument("--die-after-s", type=_nonneg, default=None, help="exit abruptly then")
    f.add_argument(
        "--ignore-heartbeats",
        action="store_true",
        help="HEARTBEAT frames do not feed the watchdog (their requests are still answered)",
    )
    f.add_argument(
        "--without-centring",
        action="store_true",
        help="offer no CENTRING capability (a v2 DSP from before the centring move)",
    )
    f.add_argument(
        "--protocol-version",
        type=int,
        default=PROTOCOL_VERSION,
        help="version sent (mismatch tests)",
    )
    f.add_argument(
        "--garbage-at-connect",
        type=_nonneg,
        nargs="?",
        const=math.inf,
        default=0.0,
        metavar="S",
        help="send random bytes instead of frames for S s after boot (no S: for ever)",
    )
    f.add_argument("--seed", type=int, default=0, help="seed of the fault injection")
    f.add_argument(
        "--thermal-fault", choices=_THERMAL_FAULTS, default="none", help="bath fault scenario"
    )
    f.add_argument(
        "--thermal-fault-at-s", type=_nonneg, default=0.0, help="... from s after each START"
    )


def run_from_args(args: argparse.Namespace) -> int:
    """Open the port, print where it is, serve until SIGTERM/SIGINT. Returns the exit code."""
    # the plant and bench (numba, scipy) load only to run: every other ``hfrr`` command
    # builds this parser too
    from server.devices.dsp.emulator import FIRMWARE_ID, Bench, DspEmulator, Faults

    if not 1 <= args.protocol_version <= 255:
        print("hfrr dsp-emulator: --protocol-version must be in 1..255", file=sys.stderr)
        return 2
    transport: Transport
    try:
        if args.pty:
            pty_t = PtyTransport()
            transport, where = pty_t, f"PTY {pty_t.path}"
        elif str(args.url).startswith("socket://"):
            host, _, port = str(args.url)[len("socket://") :].rpartition(":")
            tcp = TcpServerTransport(host or "127.0.0.1", int(port))
            transport, where = tcp, f"LISTEN socket://{tcp.address[0]}:{tcp.address[1]}"
        else:
            transport, where = SerialTransport(args.url, args.baud), f"SERIAL {args.url}"
    except (OSError, ValueError, serial.SerialException) as exc:
        print(f"hfrr dsp-emulator: cannot open the port: {exc}", file=sys.stderr)
        return 2
    faults = Faults(
        corrupt_fraction=args.corrupt_fraction,
        drop_fraction=args.drop_fraction,
        stall_after_s=args.stall_after_s,
        stall_for_s=args.stall_for_s,
        die_after_s=args.die_after_s,
        hidden_capabilities=Capability.CENTRING if args.without_centring else Capability.NONE,
        ignore_heartbeats=args.ignore_heartbeats,
        protocol_version=args.protocol_version,
        garbage_at_connect_s=args.garbage_at_connect,
        thermal=ThermalFault(kind=args.thermal_fault, at_s=args.thermal_fault_at_s),
    )
    if args.fluid is not None:
        try:
            get_fluid(args.fluid)
        except UnknownFluidError as exc:
            print(f"hfrr dsp-emulator: --fluid: {exc}", file=sys.stderr)
            return 2
    emu = DspEmulator(
        transport,
        faults=faults,
        baud=args.baud,
        heartbeat_timeout_ms=args.heartbeat_timeout_ms,
        normal_force_n=args.normal_force_n,
        seed=args.seed,
        firmware_id=args.firmware_id or FIRMWARE_ID,
        bench=Bench(fluid=args.fluid, seed=args.sim_seed, speed=args.speed),
    )
    if isinstance(transport, TcpServerTransport):
        transport.on_event = emu.say
    emu.say(where)
    signal.signal(signal.SIGTERM, emu.request_exit)
    signal.signal(signal.SIGINT, emu.request_exit)
    try:
        return emu.run()
    finally:
        transport.close()
