"""Websocket fan-out: one bounded, ordered queue per client, pages droppable, state never.

The control worker serialises each message once (without ``seq``) and hands the text to
:meth:`Hub.offer_all` on the event loop. Each client's sender task numbers the messages as it
sends them. For a slow client, the oldest queued ``page``/``heartbeat`` messages are dropped
(and counted) beyond ``page_capacity``; ``state``, ``trip``, ``cycles`` and ``queue`` messages
(every message not in :data:`DROPPABLE`) are kept in order. When a ``state`` or ``trip``
message finds more than ``lag_pages`` pages queued (the client is behind), those pages are
dropped, so that the operator's stop shows at once on every screen however far behind it is.
A client whose queue passes ``max_entries`` (a dead reader) is disconnected; when it
reconnects its ``hello`` carries the current state.

While the operator's stop or abort is handled (:meth:`Hub.hold`), senders pause before their
next send: the event loop then serves the command first, and the state message it causes
goes out right after, ahead of any stale pages.

The hub admits at most ``capacity`` viewers; operators have ``operator_reserve`` more places,
so a full house of screens never locks the operator out. Refusals are counted. A client whose
credential stops working (logout, revoke, expiry) is told to close with :meth:`Client.end`.
"""

from __future__ import annotations

import asyncio
import logging
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field

log = logging.getLogger("hfrr.hub")

#: Pages a client's queue holds before the oldest is dropped.
PAGE_CAPACITY = 50
#: Queued pages beyond which a client counts as lagging (a state message then drops them).
LAG_PAGES = 5
#: Queued messages beyond which a client counts as a dead reader and is disconnected.
MAX_ENTRIES = 20_000

DROPPABLE = frozenset({"page", "heartbeat"})
#: Messages a lagging client should see at once: its queued pages are dropped for them.
URGENT = frozenset({"state", "trip"})


@dataclass(eq=False)
class _Entry:
    kind: str
    text: str | None


@dataclass(eq=False)
class Client:
    """One websocket connection's outgoing queue."""

    send: Callable[[str], Awaitable[None]]
    role: str
    page_capacity: int = PAGE_CAPACITY
    lag_pages: int = LAG_PAGES
    max_entries: int = MAX_ENTRIES
    seq: int = 0
    dropped_pages: int = 0
    sent: int = 0
    overflowed: bool = False
    #: set while sending may go on; cleared while the operator's stop or abort is handled
    gate: asyncio.Event | None = None
    #: credential digest the client logged in with (re-checked while connected)
    credential: str | None = None
    cookie: bool = False
    #: why the server ends this connection (None while it may stay)
    ended: str | None = None
    entries: deque[_Entry] = field(default_factory=deque)
    pages: deque[_Entry] = field(default_factory=deque)
    wake: asyncio.Event = field(default_factory=asyncio.Event)

    def offer(self, kind: str, text: str) -> None:
        if self.overflowed:
            return
        entry = _Entry(kind, text)
        held = self.gate is not None and not self.gate.is_set()
        if kind in URGENT and (held or len(self.pages) > self.lag_pages):
            self._drop_pages()  # behind, or the operator's stop: old pages give way
        if kind in DROPPABLE:
            if len(self.pages) >= self.page_capacity:
                old = self.pages.popleft()
                old.text = None
                self.dropped_pages += 1
            self.pages.append(entry)
        self.entries.append(entry)
        if len(self.entries) > self.max_entries:
            self.overflowed = True
        self.wake.set()

    def _drop_pages(self) -> None:
        """A lagging client's queued pages are stale: drop them (counted) so that the state
        change behind them goes out now, not after seconds of old samples."""
        for old in self.pages:
            old.text = None
        self.dropped_pages += len(self.pages)
        self.pages.clear()

    def end(self, reason: str) -> None:
        """Ask the sender to stop; the endpoint then closes with 1008 and ``reason``."""
        self.ended = reason
        self.wake.set()

    def frame(self, text: str) -> str:
        """Number the next message: ``{"seq": n, ...}``."""
        self.seq += 1
        return f'{{"seq":{self.seq},{text[1:]}' if text != "{}" else f'{{"seq":{self.seq}}}'

    async def run(self) -> None:
        """Send queued messages in order until the connection fails or overflows."""
        while True:
            await self.wake.wait()
            self.wake.clear()
            if self.ended:
                return
            while self.entries:
                if self.overflowed or self.ended:
                    return
                entry = self.entries.popleft()
                if entry.kind in DROPPABLE and self.pages and self.pages[0] is entry:
                    self.pages.popleft()
                if entry.text is None:
                    continue
                if self.gate is not None and not self.gate.is_set():
                    await self.gate.wait()
                await self.send(self.frame(entry.text))
                self.sent += 1
            if self.overflowed:
                return


class Hub:
    """All connected clients, at most ``capacity`` viewers (see the module docstring)."""

    def __init__(self, capacity: int = 200, operator_reserve: int = 8) -> None:
        self.clients: set[Client] = set()
        self.capacity = capacity
        self.operator_reserve = operator_reserve
        self.published = 0
        self.refused = 0
        self._places = 0
        self._holds = 0
        self._gate: asyncio.Event | None = None

    def gate(self) -> asyncio.Event:
        """The event every client's sender waits on before a send (made on the loop)."""
        if self._gate is None:
            self._gate = asyncio.Event()
            self._gate.set()
        return self._gate

    def hold(self, max_s: float = 0.5) -> None:
        """Pause the fan-out while the operator's stop or abort is handled, so that the event
        loop serves the command first; released by :meth:`unhold` or after ``max_s``."""
        self._holds += 1
        self.gate().clear()
        asyncio.get_running_loop().call_later(max_s, self._expire)

    def unhold(self) -> None:
        self._holds = max(0, self._holds - 1)
        if self._holds == 0:
            self.gate().set()

    def _expire(self) -> None:
        if self._holds:
            self._holds = 0
            self.gate().set()

    def admit(self, role: str) -> bool:
        """Take a place for a new connection (release it with :meth:`release`), or count a
        refusal. Synchronous, so two handshakes cannot both take the last place."""
        limit = self.capacity + (self.operator_reserve if role == "operator" else 0)
        if self._places >= limit:
            self.refused += 1
            return False
        self._places += 1
        return True

    def release(self) -> None:
        self._places = max(0, self._places - 1)

    def add(self, client: Client) -> None:
        self.clients.add(client)

    def remove(self, client: Client) -> None:
        self.clients.discard(client)

    def offer_all(self, kind: str, text: str) -> None:
        self.published += 1
        for client in list(self.clients):
            client.offer(kind, text)

    def offer_many(self, messages: list[tuple[str, str]]) -> None:
        """Several (kind, text) messages in order, with one wake-up per client."""
        for kind, text in messages:
            self.offer_all(kind, text)

    @property
    def dropped_pages(self) -> int:
        return sum(c.dropped_pages for c in self.clients)
