"""Serial link throughput and host CPU at the full 10 kHz rate, over a pseudo-terminal.

Starts ``hfrr dsp-emulator --pty`` (the DSP side: plant + controller kernel in real time,
3 Mbaud pacing by default), connects ``SerialDspRig`` to it in this process, runs a DAC test
at 50 Hz / 200 um and polls it the way the server's control worker does (``poll(0.02)``),
for ``--seconds`` after a warm-up. Measures samples/s and frames/s delivered, bytes/s read,
the host process's CPU (all its threads: reader, heartbeat, poll loop; ``resource``) and the
emulator's (psutil), as % of one core. Finally it SIGKILLs the emulator and reports how long
the driver took to hand out the ``link_lost`` trip.

    .venv/bin/python bench/serial_link.py [--seconds 5] [--baud 3000000] [--decimation 1]
        [--firmware firmware/build/hfrr-dsp-host]   # the C firmware as the DSP side

The last line is ``samples_per_s=<n> host_cpu_pct=<n>``.
"""

from __future__ import annotations

import argparse
import resource
import signal
import subprocess
import sys
import time

import psutil

from server.devices.dsp import protocol as P
from server.devices.dsp.serial_rig import SerialDspRig
from server.spec import TestSpec

#: DAC at 50 Hz / 200 um, 6 N, 1 mm travel limit: the spec an operator would send.
CONFIG = TestSpec(controller="dac", frequency_hz=50, amplitude_um=200, ramp_s=0.3).drive_config()


def cpu_s() -> float:
    """User + system CPU of this process so far, s."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="measuring window, s")
    ap.add_argument("--warmup", type=float, default=1.0, help="running before measuring, s")
    ap.add_argument("--baud", type=int, default=3_000_000)
    ap.add_argument("--decimation", type=int, default=1)
    ap.add_argument(
        "--firmware",
        metavar="BIN",
        help="DSP side: this firmware host binary (firmware/build/"
        "hfrr-dsp-host) instead of hfrr dsp-emulator",
    )
    args = ap.parse_args()

    cmd = [sys.executable, "-m", "server.cli", "dsp-emulator", "--pty", "--baud", str(args.baud)]
    if args.firmware:
        cmd = [args.firmware, "--pty", "--baud", str(args.baud)]
    emu = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    try:
        assert emu.stdout is not None
        first = emu.stdout.readline().split()
        if not first or first[0] != "PTY":
            raise SystemExit(f"emulator did not announce a pty: {first}")
        rig = SerialDspRig(first[1], baudrate=args.baud, decimation=args.decimation)
        info = rig.connect()
        print(f"connected to {info.firmware} on {first[1]} ({info.sample_rate_hz:g} Hz)")
        rig.configure(CONFIG)
        rig.start()
        rig.start_motion()
        t_end = time.monotonic() + args.warmup
        while time.monotonic() < t_end:
            rig.poll(0.02)

        emu_ps = psutil.Process(emu.pid)
        h0 = rig.health()
        e0 = emu_ps.cpu_times()
        c0, w0 = cpu_s(), time.monotonic()
        samples = blocks = 0
        max_lag = 0.0
        while time.monotonic() - w0 < args.seconds:
            b = rig.poll(0.02)
            if b is not None:
                samples += b.n
                blocks += 1
                max_lag = max(max_lag, rig.health().lag_s)
        wall = time.monotonic() - w0
        host_cpu = 100.0 * (cpu_s() - c0) / wall
        e1 = emu_ps.cpu_times()
        emu_cpu = 100.0 * (e1.user + e1.system - e0.user - e0.system) / wall
        h1 = rig.health()
        d = {k: h1.counters[k] - h0.counters.get(k, 0) for k in h1.counters}
        print(
            f"{samples / wall:.0f} samples/s in {blocks / wall:.0f} blocks/s; "
            f"{d['frames_ok'] / wall:.0f} frames/s, {d['bytes_received'] / wall:.0f} B/s "
            f"({d['bytes_received'] * 10 / wall / args.baud:.1%} of {args.baud} baud)"
        )
        print(
            f"errors: crc {d['crc_errors']}, framing {d['framing_errors']}, samples lost "
            f"{d['samples_lost']}, DSP samples dropped {h1.counters['dsp_samples_dropped']}; "
            f"max queue lag {max_lag * 1000:.1f} ms"
        )
        print(f"CPU: host {host_cpu:.1f} % of a core, emulator {emu_cpu:.1f} %")
        want = P.dsp_to_host_bytes_per_s(args.decimation)
        link_pct = 100.0 * d["bytes_received"] * 10 / wall / args.baud
        print(
            f"protocol v{P.PROTOCOL_VERSION}: {P.SAMPLE_RECORD_LEN}-byte records, "
            f"{P.samples_per_page(args.decimation)} per page; worst-case load {want:.0f} B/s = "
            f"{100 * P.link_utilisation(args.baud, args.decimation):.1f} % of {args.baud} baud; "
            f"slow rows {d['slow_rows'] / wall:.1f}/s"
        )

        t_kill = time.monotonic()
        emu.send_signal(signal.SIGKILL)
        trip_ms = float("nan")
        while time.monotonic() - t_kill < 2.0:
            b = rig.poll(0.02)
            if b is not None and b.trip is not None:
                trip_ms = (time.monotonic() - t_kill) * 1000
                print(f"link loss: trip {b.trip!r} {trip_ms:.1f} ms after SIGKILL, {b.trip_values}")
                break
        rig.close()
        print(
            f"samples_per_s={samples / wall:.0f} host_cpu_pct={host_cpu:.1f} "
            f"bytes_per_s={d['bytes_received'] / wall:.0f} link_pct={link_pct:.1f} "
            f"record_bytes={P.SAMPLE_RECORD_LEN} samples_lost={d['samples_lost']} "
            f"dsp_dropped={h1.counters['dsp_samples_dropped']} "
            f"slow_per_s={d['slow_rows'] / wall:.1f}"
        )
        return 0
    finally:
        if emu.poll() is None:
            emu.kill()
        emu.wait(10)


if __name__ == "__main__":
    raise SystemExit(main())
