"""Shared fixtures: a real ``hfrr serve`` subprocess on a free loopback port."""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import pytest

#: Debian's Chromium and the flags it needs here (headless, root, closed network).
CHROMIUM = os.environ.get("HFRR_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]

#: The samples CSV's columns in order: the format clients parse, so spelled out, not derived.
SAMPLE_COLUMNS_CSV = [
    "t_s",
    "position_um",
    "voltage_v",
    "friction_n",
    "normal_force_n",
    "amplitude_um",
    "offset_um",
    "target_um",
    "true_position_um",
    "contact_potential_v",  # issue 12: new columns at the end
]

#: A 2 s run of the ISO 12156-1 recipe's condition (REST spec): far short of its 75 min and
#: without a bath temperature, so it never makes a standard result.
SHORT_ISO_RUN: dict[str, Any] = {
    "recipe": "iso-12156-1",
    "recipe_condition": 0,
    "frequency_hz": 50,
    "amplitude_um": 500,
    "normal_force_n": 1.96133,
    "duration_s": 2,
    "ramp_s": 0.2,
}

#: An unstable PR loop (REST spec): it trips ``travel`` at 800 µm well before the 30 s end,
#: and friction then holds the plate far off centre.
UNSTABLE_PR_RUN: dict[str, Any] = {
    "controller": "pr",
    "gains": {"kp": 2e5, "ki": 1e6},
    "frequency_hz": 50,
    "amplitude_um": 200,
    "ramp_s": 0,
    "duration_s": 30,
    "limits": {"travel_limit_um": 800},
}

#: The PostgreSQL test cluster (scripts/test sets it); without it the PostgreSQL tests skip.
POSTGRES_URL = os.environ.get("HFRR_TEST_POSTGRES_URL")


@contextlib.contextmanager
def postgres_database(prefix: str) -> Iterator[str]:
    """A new, empty database on the test cluster (its URL), dropped afterwards; skips the test
    when no cluster is set."""
    if not POSTGRES_URL:
        pytest.skip("HFRR_TEST_POSTGRES_URL is not set (scripts/test sets it)")
    pytest.importorskip("psycopg")
    import sqlalchemy as sa

    name = f"{prefix}_{secrets.token_hex(4)}"
    admin = sa.create_engine(POSTGRES_URL, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.exec_driver_sql(f'CREATE DATABASE "{name}"')
    try:
        yield sa.make_url(POSTGRES_URL).set(database=name).render_as_string(hide_password=False)
    finally:
        with admin.connect() as c:
            c.exec_driver_sql(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
        admin.dispose()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for(cond: Callable[[], Any], timeout: float = 30.0, every: float = 0.05) -> Any:
    """Poll ``cond`` until it returns something truthy; fail after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    last: Any = None
    while time.monotonic() < deadline:
        last = cond()
        if last:
            return last
        time.sleep(every)
    raise AssertionError(f"condition not met within {timeout} s (last: {last!r})")


def ws_recv(ws: Any, timeout: float = 10.0) -> dict[str, Any]:
    """The next websocket message, parsed (``ws`` is a websockets sync client)."""
    msg: dict[str, Any] = json.loads(ws.recv(timeout=timeout))
    return msg


def ws_until(
    ws: Any, pred: Callable[[dict[str, Any]], bool], timeout: float = 60.0
) -> dict[str, Any]:
    """Read websocket messages until one satisfies ``pred``; fail after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = ws_recv(ws, timeout=max(0.05, deadline - time.monotonic()))
        if pred(m):
            return m
    raise AssertionError(f"message not seen within {timeout} s")


@dataclass
class Server:
    """A running ``hfrr serve`` process."""

    proc: subprocess.Popen[bytes]
    port: int
    data_dir: Path
    log_path: Path
    args: list[str] = field(default_factory=list)

    @property
    def base(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def ws_url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/ws"

    def tokens(self) -> dict[str, str]:
        return json.loads((self.data_dir / "tokens.json").read_text())

    @property
    def operator(self) -> str:
        return self.tokens()["operator"]

    @property
    def viewer(self) -> str:
        return self.tokens()["viewer"]

    def client(self, token: str | None = None, **kw: Any) -> httpx.Client:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        return httpx.Client(base_url=self.base, headers=headers, timeout=10.0, **kw)

    def op(self) -> httpx.Client:
        return self.client(self.operator)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def stop(self, sig: int = signal.SIGTERM) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


def start_server(
    data_dir: Path, *args: str, env: dict[str, str] | None = None, port: int | None = None
) -> Server:
    """Start ``hfrr serve`` (sim rig unless args say otherwise) and wait for /healthz."""
    port = port or free_port()
    data_dir.mkdir(parents=True, exist_ok=True)
    log_path = data_dir / f"server-{port}.log"
    cmd = [
        sys.executable,
        "-m",
        "server.cli",
        "serve",
        "--port",
        str(port),
        "--data-dir",
        str(data_dir),
        *args,
    ]
    full_env = dict(os.environ)
    full_env.update(env or {})
    with log_path.open("wb") as fh:
        proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, env=full_env)
    srv = Server(proc, port, data_dir, log_path, list(args))

    def up() -> bool:
        if proc.poll() is not None:
            raise AssertionError(f"server exited {proc.returncode}:\n{srv.log()}")
        try:
            return httpx.get(f"{srv.base}/healthz", timeout=1.0).status_code == 200
        except httpx.HTTPError:
            return False

    wait_for(up, timeout=60.0, every=0.1)
    return srv


@pytest.fixture
def server_factory(tmp_path: Path) -> Iterator[Callable[..., Server]]:
    started: list[Server] = []

    def make(*args: str, data_dir: Path | None = None, **kw: Any) -> Server:
        srv = start_server(data_dir or tmp_path / f"data{len(started)}", *args, **kw)
        started.append(srv)
        return srv

    make.started = started  # type: ignore[attr-defined]  # for the failure report below
    yield make
    for srv in started:
        srv.stop()


def _servers_of(item: pytest.Item) -> list[Server]:
    out: list[Server] = []
    for value in getattr(item, "funcargs", {}).values():
        if isinstance(value, Server):
            out.append(value)
        started = getattr(value, "started", None)  # server_factory's list (another
        if isinstance(started, list):  # fixture's "started" attribute is left alone)
            out.extend(s for s in started if isinstance(s, Server))
    return list({id(s): s for s in out}.values())


#: The slowest test files (s each on this 2-core machine, `scripts/test --durations=0`),
#: collected first: with ``--dist loadfile`` the workers take files in collection order, so
#: a long file started last would leave the other worker idle until it ends.
SLOW_FILES = (
    "test_serial_dsp.py",  # 88
    "test_ui_queue.py",  # 66
    "test_ui.py",  # 61
    "test_iso_emulator.py",  # 55
    "test_ui_words.py",  # 54
    "test_ui_iso_operator.py",  # 53
    "test_fuzz_api.py",  # 51
    "test_hardening.py",  # 45
)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The :data:`SLOW_FILES` first, in that order; every other file keeps its place."""
    rank = {name: n for n, name in enumerate(SLOW_FILES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    """A failed test's report shows the end of each of its servers' logs (access lines
    left out), so that a failure seen only in CI says what the server did."""
    outcome = yield
    report = outcome.get_result()
    if report.when != "call" or not report.failed:
        return
    for srv in _servers_of(item):
        with contextlib.suppress(OSError):
            lines = [ln for ln in srv.log().splitlines() if '" 200 OK' not in ln]
            report.sections.append((f"server :{srv.port} log (end)", "\n".join(lines[-60:])))


@pytest.fixture
def server(server_factory: Callable[..., Server]) -> Server:
    """A sim server at speed 5."""
    return server_factory("--speed", "5")


def module_server(dir_name: str, *args: str, name: str = "srv") -> Any:
    """A module-scoped fixture ``name``: one ``hfrr serve`` with ``args`` for all the
    module's tests, its data directory a temporary ``dir_name``."""

    @pytest.fixture(scope="module", name=name)
    def one_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
        s = start_server(tmp_path_factory.mktemp(dir_name), *args)
        yield s
        s.stop()

    return one_server


# ---------------------------------------------------------------------------------------------
# The DSP emulator (`hfrr dsp-emulator`) as a subprocess, and a serial server on it
# ---------------------------------------------------------------------------------------------


class Emulator:
    """``hfrr dsp-emulator`` (or another DSP program given as ``command``, e.g. the host
    firmware) with its stdout lines collected (arrival time, text)."""

    def __init__(
        self,
        *args: str,
        pty: bool = True,
        wait: bool = True,
        command: Sequence[str] = (sys.executable, "-m", "server.cli", "dsp-emulator"),
    ) -> None:
        cmd = [*command, *(["--pty"] if pty else [])]
        self.proc = subprocess.Popen(
            [*cmd, *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1
        )
        self.lines: list[tuple[float, str]] = []
        self._eof = False
        self._cv = threading.Condition()
        threading.Thread(target=self._pump, daemon=True).start()
        self.url = self.path = ""
        if wait:
            self.ready()

    def ready(self) -> Emulator:
        """Wait for the first line, which names the port: ``url`` (and ``path`` for a pty)."""
        _, first = self.wait_line(lambda s: s.startswith(("PTY ", "LISTEN ", "SERIAL ")), 60.0)
        self.url = self.path = first.split()[1]
        return self

    def _pump(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._cv:
                self.lines.append((time.monotonic(), line.rstrip("\n")))
                self._cv.notify_all()
        with self._cv:
            self._eof = True
            self._cv.notify_all()

    def wait_line(
        self, pred: Callable[[str], bool], timeout: float = 10.0, nth: int = 1
    ) -> tuple[float, str]:
        """The ``nth`` line (arrival time, text) matching ``pred``; fails after ``timeout``."""
        deadline = time.monotonic() + timeout
        with self._cv:
            while True:
                hits = [(at, text) for at, text in self.lines if pred(text)]
                if len(hits) >= nth:
                    return hits[nth - 1]
                left = deadline - time.monotonic()
                if left <= 0 or self._eof:
                    out = "\n".join(t for _, t in self.lines)
                    raise AssertionError(f"emulator line not seen within {timeout} s:\n{out}")
                self._cv.wait(min(left, 0.1))

    def text(self) -> str:
        with self._cv:
            return "\n".join(t for _, t in self.lines)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.kill()


@pytest.fixture
def emulators() -> Iterator[Callable[..., Emulator]]:
    started: list[Emulator] = []

    def make(*args: str, pty: bool = True, wait: bool = True) -> Emulator:
        emu = Emulator(*args, pty=pty, wait=wait)
        started.append(emu)
        return emu

    yield make
    for emu in started:
        emu.stop()


@pytest.fixture(scope="module")
def shared_emu() -> Iterator[Emulator]:
    emu = Emulator()
    yield emu
    emu.stop()


@pytest.fixture
def emulated_server(
    emulators: Callable[..., Emulator], server_factory: Callable[..., Server]
) -> Callable[..., tuple[Emulator, Server]]:
    """Start an emulator on a pty (with the given options) and ``hfrr serve --rig serial`` on
    it; both are stopped at the end of the test."""

    def make(*emulator_args: str) -> tuple[Emulator, Server]:
        emu = emulators(*emulator_args)
        srv = server_factory("--rig", "serial", "--port-url", emu.path, "--rig-id", "dsp-1")
        return emu, srv

    return make
