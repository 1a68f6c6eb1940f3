"""FastAPI app factory: the lifespan owns the rig worker; routes are thin."""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import logging
import sys
import threading
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from pydantic import BaseModel

from server import __version__
from server.api import errors, web
from server.api.deps import AppState
from server.api.guard import HostPolicy, RequestGuard
from server.api.routes import auth as auth_routes
from server.api.routes import compare as compare_routes
from server.api.routes import fluids as fluids_routes
from server.api.routes import lab as lab_routes
from server.api.routes import parquet as parquet_routes
from server.api.routes import queue as queue_routes
from server.api.routes import report as report_routes
from server.api.routes import results as results_routes
from server.api.routes import rig as rig_routes
from server.api.routes import runs as runs_routes
from server.api.ws import router as ws_router
from server.auth import (
    Authenticator,
    Principal,
    Role,
    Tokens,
    ensure_legacy_users,
    load_tokens,
)
from server.config import Settings
from server.devices.rig import Rig
from server.hub import DROPPABLE, Client, Hub
from server.lab.service import LabService
from server.model.messages import Cycles, Heartbeat, QueueMsg
from server.model.rig import Liveness
from server.runs.manager import RigService, RunRecorder
from server.scheduling.conformance import run_conformance
from server.scheduling.queue import MemoryStore, Queue
from server.storage.db import RunDatabase, default_url
from server.storage.recorder import StorageRecorder, make_recorder
from server.storage.users import UserStore

log = logging.getLogger("hfrr.app")

WEB_DIR = Path(__file__).resolve().parent.parent / "web"


def is_loopback(host: str) -> bool:
    if host in ("localhost", "ip6-localhost"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_settings(settings: Settings) -> None:
    """Refuse unsafe combinations before anything starts."""
    if settings.no_auth and not is_loopback(settings.host):
        raise ValueError(
            f"--no-auth is only allowed on a loopback address; refusing to serve an "
            f"unauthenticated rig on {settings.host!r}"
        )


def make_rig(settings: Settings) -> Rig:
    """The rig the settings ask for."""
    if settings.rig == "sim":
        from server.devices.sim.simulated_rig import SimulatedRig

        return SimulatedRig(rig_id=settings.rig_id, speed=settings.speed)
    from server.devices.dsp.serial_rig import SerialDspRig

    if not settings.port_url:
        raise ValueError("the serial rig needs --port-url (device path, pty or socket:// URL)")
    return SerialDspRig(
        settings.port_url,
        rig_id=settings.rig_id,
        baudrate=settings.serial_baud,
        decimation=settings.serial_decimation,
        heartbeat_timeout_ms=settings.dsp_heartbeat_timeout_ms,
    )


def create_app(
    settings: Settings | None = None,
    *,
    rig: Rig | None = None,
    recorder_factory: Callable[[Settings], RunRecorder] | None = None,
) -> FastAPI:
    """Build the app. The rig worker starts in the lifespan and stops with it."""
    settings = settings or Settings()
    check_settings(settings)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        hub = Hub(capacity=settings.max_ws_clients)
        fanout = Fanout(hub, asyncio.get_running_loop())
        publish = fanout.publish
        the_rig = rig or make_rig(settings)
        recorder = (
            recorder_factory(settings)
            if recorder_factory
            else make_recorder(settings, conformance=run_conformance)
        )
        runlog = recorder if isinstance(recorder, StorageRecorder) else None
        userdb = None if runlog is not None else _user_database(settings)
        auth, tokens = await asyncio.to_thread(_make_auth, settings, runlog, userdb)
        service = RigService(
            the_rig,
            publish,
            rig_id=settings.rig_id,
            recorder=recorder,
            bus_voltage_v=settings.bus_voltage_v,
        )
        service.start_worker()
        queue = Queue(
            runlog.queue_store() if runlog is not None else MemoryStore(),
            service,
            auto_confirm=settings.rig == "sim" and settings.sim_auto_confirm,
            max_items=settings.max_queue_items,
        )
        queue.on_change = lambda snap: publish(QueueMsg(queue=snap))
        app.state.hfrr = AppState(settings, auth, hub, service, queue, runlog)
        lab = (
            None
            if runlog is None
            else LabService(service, runlog.db.engine, settings.calibration_policy)
        )
        app.state.lab = lab
        if lab is not None:
            queue.gate = lab  # the calibration policy on queue starts too
            lab.start()
        beat = asyncio.create_task(_heartbeats(service, hub, publish))
        runner = asyncio.create_task(queue.run_forever())
        recheck = asyncio.create_task(_recheck_clients(auth, hub))
        _announce(settings, tokens.operator if tokens else None)
        try:
            yield
        finally:
            for task in (runner, beat, recheck):
                task.cancel()
                with contextlib.suppress(BaseException):
                    await task
            if lab is not None:
                await asyncio.to_thread(lab.stop)
            await asyncio.to_thread(service.shutdown)
            if runlog is not None:
                await asyncio.to_thread(runlog.close)
            if userdb is not None:
                userdb.dispose()

    app = FastAPI(
        title="HFRR Dashboard",
        version=__version__,
        description="Control, live telemetry and run log of a High Frequency Reciprocating Rig.",
        lifespan=lifespan,
    )

    _add_guards(app, settings)

    _include_routes(app)
    return app


async def healthz(request: Request) -> Liveness:
    """Liveness (no token needed)."""
    st: AppState = request.app.state.hfrr
    return Liveness(worker_alive=st.service.worker_alive, version=__version__)


def _include_routes(app: FastAPI) -> None:
    """Every router of the product, in the order /docs lists them."""
    app.add_api_route(
        "/healthz", healthz, methods=["GET"], tags=["health"], summary="Liveness (no token needed)"
    )
    for module in (
        auth_routes,
        rig_routes,
        runs_routes,
        parquet_routes,
        results_routes,
        report_routes,
        queue_routes,
        fluids_routes,
        lab_routes,
        compare_routes,
    ):
        app.include_router(module.router)
    app.include_router(ws_router)
    app.include_router(lab_routes.pages)
    web.include(app)


#: Requests during which the websocket fan-out pauses (the operator's way to make it safe).
CONTROL_PATHS = frozenset({"/api/rig/stop", "/api/rig/abort"})


class ControlFirst:
    """ASGI middleware: while a stop or abort request is handled, the hub's senders pause
    (at most 0.5 s), so the one event loop works on the command, not on hundreds of viewers'
    pages; the state change goes out as soon as the answer has."""

    def __init__(self, app: Any) -> None:
        self.app = app

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if (
            scope["type"] != "http"
            or scope["method"] != "POST"
            or (scope["path"] not in CONTROL_PATHS)
        ):
            await self.app(scope, receive, send)
            return
        st: AppState | None = getattr(scope["app"].state, "hfrr", None)
        if st is None:
            await self.app(scope, receive, send)
            return
        st.hub.hold()
        try:
            await self.app(scope, receive, send)
        finally:
            st.hub.unhold()


class Fanout:
    """The worker's ``publish``: each message serialised once (without ``seq``) and handed
    to the hub on the event loop. ``cycles`` messages of a run are merged and go out at most
    every ``cycles_every_s`` (with the next page) and always before a state or trip message,
    so viewers get a few cycle lists a second instead of one message per cycle (250/s at
    --speed 5), and every cycle of a run before the run's end."""

    def __init__(
        self, hub: Hub, loop: asyncio.AbstractEventLoop, cycles_every_s: float = 0.25
    ) -> None:
        self.hub = hub
        self.loop = loop
        self.cycles_every_s = cycles_every_s
        self._lock = threading.Lock()
        self._cycles: Cycles | None = None
        self._cycles_at = 0.0

    def publish(self, msg: BaseModel) -> None:
        out: list[tuple[str, str]] = []
        with self._lock:
            pending = self._cycles
            if isinstance(msg, Cycles):
                if pending is not None and pending.run_id == msg.run_id:
                    pending.metrics.extend(msg.metrics)
                    return
                self._cycles = msg.model_copy(update={"metrics": list(msg.metrics)})
                if pending is None:
                    return
            elif (
                pending is not None
                and str(getattr(msg, "type", "")) in DROPPABLE
                and time.monotonic() - self._cycles_at < self.cycles_every_s
            ):
                pending = None  # not yet: the cycles wait for a later page
            else:
                self._cycles = None
            if pending is not None:
                self._cycles_at = time.monotonic()
                out.append(("cycles", pending.model_dump_json(exclude={"seq"})))
            if not isinstance(msg, Cycles):
                out.append((str(getattr(msg, "type", "msg")), msg.model_dump_json(exclude={"seq"})))
        with contextlib.suppress(RuntimeError):  # loop closing at shutdown
            self.loop.call_soon_threadsafe(self.hub.offer_many, out)


def _add_guards(app: FastAPI, settings: Settings) -> None:
    """Error handlers and the request middlewares (stop/abort first; Host, Origin, size)."""
    errors.install(app)
    app.add_middleware(ControlFirst)
    # one plain ASGI middleware (Host, Origin, body size): no extra task per request
    app.add_middleware(
        RequestGuard,
        hosts=HostPolicy(settings.allowed_hosts, bound_host=settings.host),
        max_body_bytes=settings.max_body_bytes,
        allowed_origins=settings.allowed_origins,
    )


def _make_auth(
    settings: Settings, runlog: StorageRecorder | None, userdb: RunDatabase | None
) -> tuple[Authenticator, Tokens | None]:
    """The authenticator over the users in the run database (or ``userdb`` without a run
    log); the tokens of tokens.json / the settings become users ``operator`` and ``viewer``."""
    db = runlog.db if runlog is not None else userdb
    assert db is not None
    users = UserStore(db.engine)
    tokens = None
    if not settings.no_auth:
        tokens = load_tokens(settings.data_dir, settings.operator_token, settings.viewer_token)
        ensure_legacy_users(users, tokens, settings.rig_id)
    return Authenticator(users, enabled=not settings.no_auth), tokens


def _user_database(settings: Settings) -> RunDatabase:
    """The run database for the users when the server runs without a run log (tests)."""
    return RunDatabase(settings.database_url or default_url(settings.data_dir))


async def _recheck_clients(auth: Authenticator, hub: Hub, every_s: float = 1.0) -> None:
    """Close the websockets whose session or token stopped working (logout, revoke, expiry):
    each distinct credential is looked up once per round, off the event loop."""
    while True:
        await asyncio.sleep(every_s)
        groups: dict[tuple[str, bool], list[Client]] = {}
        for c in list(hub.clients):
            if c.credential is not None and c.ended is None:
                groups.setdefault((c.credential, c.cookie), []).append(c)
        for (credential, cookie), clients in groups.items():
            p = Principal(Role.VIEWER, "", cookie=cookie, credential=credential)
            try:
                ok = await asyncio.to_thread(auth.still_valid, p)
            except Exception:
                log.exception("websocket credential re-check failed")
                continue
            if not ok:
                for c in clients:
                    c.end("session ended (logout, revoked or expired)")


async def _heartbeats(
    service: RigService, hub: Hub, publish: Callable[[BaseModel], None], every_s: float = 1.0
) -> None:
    while True:
        await asyncio.sleep(every_s)
        health = service.health()
        publish(Heartbeat(time=time.time(), health=health, dropped_pages=hub.dropped_pages))


def _announce(settings: Settings, operator_token: str | None) -> None:
    host = settings.host if ":" not in settings.host else f"[{settings.host}]"
    base = f"http://{host}:{settings.port}"
    if operator_token:
        msg = (
            f"HFRR Dashboard ({settings.rig} rig) at {base}/\n"
            f"    open as operator: {base}/login?token={operator_token}\n"
            f"    tokens are kept in {settings.data_dir / 'tokens.json'}"
        )
    else:
        msg = f"HFRR Dashboard ({settings.rig} rig) at {base}/ (no access control)"
    print(msg, file=sys.stderr, flush=True)
