"""The ``hfrr`` command: simulate, validate, serve."""

from __future__ import annotations

import argparse
import json
import os
import socket
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import get_args

from pydantic import ValidationError
from pydantic.fields import FieldInfo

from server import users_cli
from server.controllers.gains import Window


def _gain(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    try:
        return name.strip(), float(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"gain {name!r}: {value!r} is not a number") from exc


#: ``hfrr simulate`` flags that are SimulationSpec fields of one number each (µm, Hz, N, s, V).
_SIMULATE_NUMBERS = (
    "frequency_hz",
    "amplitude_um",
    "normal_force_n",
    "duration_s",
    "ramp_s",
    "voltage_amplitude_v",
    "travel_limit_um",
)


def _field_help(info: FieldInfo) -> str:
    """A field's description and its bounds, e.g. 'drive frequency, Hz; 1 <= value <= 200'."""
    bounds = []
    for m in info.metadata:
        for attr, word in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")):
            value = getattr(m, attr, None)
            if value is not None:
                bounds.append(f"{word} {value:g}")
    text = info.description or ""
    if bounds:
        text += ("; " if text else "") + "value " + ", ".join(bounds)
    default = info.get_default(call_default_factory=True)
    return text + (f" (default {default:g})" if isinstance(default, float) else "")


def _add_simulate(sub: argparse._SubParsersAction) -> None:
    from server.controllers.gains import ControllerKind
    from server.offline.spec import SimulationSpec

    fields = SimulationSpec.model_fields
    p = sub.add_parser("simulate", help="run one closed-loop test on the simulated rig")
    p.add_argument(
        "--controller",
        choices=[k.value for k in ControllerKind if k is not ControllerKind.OFF],
        default=fields["controller"].default.value,
        help=fields["controller"].description,
    )
    for name in _SIMULATE_NUMBERS:
        info = fields[name]
        p.add_argument(
            "--" + name.replace("_", "-"),
            type=float,
            default=info.get_default(call_default_factory=True),
            help=_field_help(info),
        )
    p.add_argument(
        "--gain",
        type=_gain,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="controller gain in SI (PI/PR: kp, ki; DAC: kp, ki, kpb, kib); repeatable",
    )
    p.add_argument(
        "--window",
        choices=list(get_args(Window)),
        default=fields["window"].default,
        help=fields["window"].description,
    )
    p.add_argument("--csv", type=Path, default=None, help="write every sample to this CSV")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object")


def _cmd_simulate(args: argparse.Namespace) -> int:
    from server.offline.simulate import SimulationSpec, run_simulation, write_csv

    try:
        spec = SimulationSpec(
            controller=args.controller,
            gains=dict(args.gain),
            window=args.window,
            **{name: getattr(args, name) for name in _SIMULATE_NUMBERS},
        )
        result = run_simulation(spec)
    except (ValidationError, ValueError) as exc:
        print(f"hfrr simulate: {exc}", file=sys.stderr)
        return 2
    if args.csv:
        write_csv(result, args.csv)
    s = result.summary
    if args.json:
        print(json.dumps(s))
    else:
        for key, value in s.items():
            print(f"{key:>22}: {value}")
    return 0


def _cmd_validate(args: argparse.Namespace) -> int:
    from server.offline.validation import run_validation

    run_validation(out_dir=args.out, docs_path=args.report)
    return 0


def _speed(text: str) -> float | None:
    if text == "max":
        return None
    try:
        value = float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"speed must be a number or 'max', got {text!r}") from exc
    if value <= 0:
        raise argparse.ArgumentTypeError("speed must be positive")
    return value


_UNSET = object()


def _add_serve(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="run the server (dashboard, REST, websocket)")
    p.add_argument("--host", default=_UNSET, help="bind address (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=_UNSET, help="TCP port (default 8000)")
    p.add_argument("--rig", choices=["sim", "serial"], default=_UNSET)
    p.add_argument("--speed", type=_speed, default=_UNSET, help="sim only: x real time, or 'max'")
    p.add_argument("--data-dir", type=Path, default=_UNSET)
    p.add_argument("--rig-id", default=_UNSET)
    p.add_argument("--port-url", default=_UNSET, help="serial rig: device, pty or socket:// URL")
    p.add_argument(
        "--no-auth",
        action="store_const",
        const=True,
        default=_UNSET,
        help="no access control (loopback addresses only)",
    )
    p.add_argument("--log-level", default="info")


def _cmd_serve(args: argparse.Namespace) -> int:
    import logging

    import uvicorn

    from server.app import check_settings, create_app
    from server.config import Settings

    overrides = {
        k: getattr(args, k)
        for k in ("host", "port", "rig", "speed", "data_dir", "rig_id", "port_url", "no_auth")
        if getattr(args, k) is not _UNSET
    }
    try:
        settings = Settings(**overrides)
        check_settings(settings)
    except (ValidationError, ValueError) as exc:
        print(f"hfrr serve: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(
        level=args.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    from server.app import make_rig
    from server.devices.rig import RigError

    try:
        rig = make_rig(settings)
        rig.connect()
    except (RigError, ValueError, OSError) as exc:
        print(f"hfrr serve: cannot use the {settings.rig} rig: {exc}", file=sys.stderr)
        return 2
    app = create_app(settings, rig=rig)
    try:
        sock = listening_socket(settings.host, settings.port)
    except OSError as exc:
        print(
            f"hfrr serve: cannot listen on {settings.host}:{settings.port}: {exc}", file=sys.stderr
        )
        return 2
    from server.api import logredact

    proxies = settings.trusted_proxies
    config = uvicorn.Config(
        app,
        log_level=args.log_level,
        # X-Forwarded-* only from configured proxies: uvicorn trusts 127.0.0.1 by default,
        # so any local process could put a false address into the audit.
        proxy_headers=bool(proxies),
        forwarded_allow_ips=list(proxies) or None,
        # deflate compresses each message once per client: on a LAN the CPU it costs at
        # 200 viewers delays the operator's commands far more than the bytes it saves.
        ws_per_message_deflate=False,
        # the sans-I/O websockets protocol: no task per connection, cheaper per message
        ws="websockets-sansio",
    )
    logredact.install()
    uvicorn.Server(config).run(sockets=[sock])
    return 0


#: Kernel send buffer of every connection, bytes (the kernel doubles it). Left to autotuning,
#: Linux grows a stalled websocket reader's buffer to ~4 MB, which hides ~20 s of backlog
#: from the bounded per-client queue that is meant to drop its pages.
SEND_BUFFER_BYTES = 256 * 1024


def listening_socket(host: str, port: int) -> socket.socket:
    """A bound, listening TCP socket whose accepted connections inherit SO_SNDBUF. Its
    protocol is IPPROTO_TCP so asyncio sets TCP_NODELAY on them (it checks ``sock.proto``):
    with proto 0, Nagle held each response's body behind its headers for a delayed ACK, 40 ms
    on every keep-alive request."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
    sock.bind((host, port))
    sock.listen(128)
    sock.set_inheritable(True)
    return sock


def _cmd_dsp_emulator(args: argparse.Namespace) -> int:
    if getattr(args, "emulator_missing", False):
        print("hfrr dsp-emulator: not built yet", file=sys.stderr)
        return 1
    from server.devices.dsp.emulator_cli import run_from_args

    return run_from_args(args)


def _add_queue(sub: argparse._SubParsersAction) -> None:
    q = sub.add_parser("queue", help="add to / list the queue of a running server")
    qsub = q.add_subparsers(dest="queue_command", required=True)
    for name in ("add", "list"):
        p = qsub.add_parser(name)
        p.add_argument("--url", default=os.environ.get("HFRR_URL", "http://127.0.0.1:8000"))
        p.add_argument(
            "--token",
            default=os.environ.get("HFRR_TOKEN"),
            help="operator token (HFRR_TOKEN); an older token beginning with '-' as --token=TOKEN",
        )
        if name == "add":
            p.add_argument("--recipe", help="recipe name, e.g. iso-12156-1")
            p.add_argument("--condition", default="0", help="condition index or 'all'")
            p.add_argument("--spec", help="a TestSpec as JSON, or @FILE")
            p.add_argument("--sample", dest="sample_label")
            p.add_argument("--specimen", dest="specimen_label")
            p.add_argument("--operator")


def _http(url: str, token: str | None, body: object | None) -> tuple[int, str]:
    """GET (``body`` None) or POST JSON with the standard library: (status, text)."""
    import urllib.error
    import urllib.request

    headers = {"Authorization": f"Bearer {token}"} if token else {}
    data = None
    if body is not None:
        data = json.dumps(body).encode()
        headers["Content-Type"] = "application/json"
    req = urllib.request.Request(url, data=data, headers=headers)
    try:
        with urllib.request.urlopen(req, timeout=10.0) as resp:
            return int(resp.status), resp.read().decode()
    except urllib.error.HTTPError as exc:
        return int(exc.code), exc.read().decode(errors="replace")


def _cmd_queue(args: argparse.Namespace) -> int:
    import urllib.error

    url = args.url.rstrip("/") + "/api/queue"
    try:
        if args.queue_command == "list":
            code, text = _http(url, args.token, None)
        else:
            body: dict[str, object] = {}
            if args.spec:
                text = Path(args.spec[1:]).read_text() if args.spec.startswith("@") else args.spec
                body["spec"] = json.loads(text)
            if args.recipe:
                body["recipe"] = args.recipe
                body["condition"] = "all" if args.condition == "all" else int(args.condition)
            for key in ("sample_label", "specimen_label", "operator"):
                if getattr(args, key):
                    body[key] = getattr(args, key)
            code, text = _http(url, args.token, body)
    except (urllib.error.URLError, OSError, ValueError) as exc:
        print(f"hfrr queue: {exc}", file=sys.stderr)
        return 2
    if code >= 400:
        print(f"hfrr queue: HTTP {code}: {text}", file=sys.stderr)
        return 2
    data = json.loads(text)
    for item in data.get("items", []):
        spec = item["spec"]
        drive = (
            f"{spec['frequency_hz']:g} Hz {spec['amplitude_um']:g} um "
            f"{spec['normal_force_n']:g} N {spec['duration_s']:g} s"
        )
        labels = f"{spec.get('recipe') or '-'}  {spec.get('sample_label') or ''}"
        outcome = item.get("outcome") or ""
        print(
            f"{item['id']}  {item['status']:<18} {spec['controller']:<9} "
            f"{drive}  {labels}  {outcome}"
        )
    if data.get("paused"):
        print("(queue paused)")
    return 0


def _add_batch(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("batch", help="run a plan of tests on the simulated rig, no server")
    p.add_argument("plan", type=Path, help="JSON list of queue requests (spec or recipe)")
    p.add_argument("--speed", type=_speed, default=None, help="x real time or 'max' (default)")
    p.add_argument("--out", type=Path, default=Path("out/batch"), help="CSV output directory")
    p.add_argument("--data-dir", type=Path, default=None, help="run database directory")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--csv", choices=("all", "cycles", "none"), default="all", help="CSVs to write")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="worker processes")


def _cmd_batch(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from server.config import Settings
    from server.scheduling.batch import load_plan, run_batch

    try:
        specs = load_plan(args.plan)
        settings = Settings(**({"data_dir": args.data_dir} if args.data_dir else {}))
    except (OSError, ValueError, ValidationError) as exc:
        print(f"hfrr batch: {args.plan}: {exc}", file=sys.stderr)
        return 2
    if not specs:
        print("hfrr batch: the plan has no tests", file=sys.stderr)
        return 2
    if args.jobs < 1:
        print("hfrr batch: --jobs must be at least 1", file=sys.stderr)
        return 2
    results = run_batch(
        specs, settings=settings, out_dir=args.out, speed=args.speed, csv=args.csv, jobs=args.jobs
    )
    if args.json:
        print(json.dumps([asdict(r) for r in results]))
    else:
        for r in results:
            print(
                f"{r.run_id}  {r.outcome:<10} {r.reason or '':<18} sim {r.simulated_s:8.1f} s "
                f"wall {r.wall_s:7.1f} s  conformance {r.conformance or '-'}"
            )
    return 0 if all(r.outcome == "completed" for r in results) else 1


def _cmd_fluids(args: argparse.Namespace) -> int:
    from server.fluids import list_fluids

    fluids = list_fluids()
    if args.json:
        print(json.dumps([f.model_dump(mode="json") for f in fluids]))
        return 0
    print(f"{'name':<16} {'typical MWSD at 60 °C':<22} title")
    for f in fluids:
        lo, hi = f.target_mwsd_um
        print(f"{f.name:<16} {f'{lo:g}-{hi:g} µm':<22} {f.title}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hfrr", description="HFRR Dashboard")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_simulate(sub)
    v = sub.add_parser("validate", help="reproduce the paper's section IV in simulation")
    v.add_argument("--out", type=Path, default=Path("out/validation"))
    v.add_argument(
        "--report", type=Path, default=Path("docs/validation.md"), help="markdown report path"
    )
    _add_serve(sub)
    _add_queue(sub)
    _add_batch(sub)
    f = sub.add_parser("fluids", help="list the simulated fluids (TestSpec 'fluid')")
    f.add_argument("--json", action="store_true", help="print them as a JSON list")
    users_cli.add_parser(sub)
    e = sub.add_parser("dsp-emulator", help="emulate the rig's DSP behind the serial protocol")
    try:
        from server.devices.dsp.emulator_cli import configure_parser
    except ModuleNotFoundError:
        e.set_defaults(emulator_missing=True)
    else:
        configure_parser(e)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    handlers = {
        "simulate": _cmd_simulate,
        "validate": _cmd_validate,
        "serve": _cmd_serve,
        "dsp-emulator": _cmd_dsp_emulator,
        "queue": _cmd_queue,
        "batch": _cmd_batch,
        "fluids": _cmd_fluids,
        "user": users_cli.run,
    }
    return handlers[args.command](args)


if __name__ == "__main__":
    raise SystemExit(main())
