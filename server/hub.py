"""Websocket fan-out: one bounded, ordered queue per client, pages droppable, state never.

The control worker serialises each message once (without ``seq``) and hands the text to
:meth:`Hub.offer_all` on the event loop. Each client's sender task numbers the messages as it
sends them. For a slow client, the oldest queued ``page``/``heartbeat`` messages are dropped
(and counted) beyond ``page_capacity``; ``state``, ``trip`` and ``cycle`` messages are kept in
order. A client whose queue passes ``max_entries`` (a dead reader) is disconnected; when it
reconnects its ``hello`` carries the current state.
"""

from __future__ import annotations

import asyncio
import logging
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field

log = logging.getLogger("hfrr.hub")

DROPPABLE = frozenset({"page", "heartbeat"})


@dataclass(eq=False)
class _Entry:
    kind: str
    text: str | None


@dataclass(eq=False)
class Client:
    """One websocket connection's outgoing queue."""

    send: Callable[[str], Awaitable[None]]
    role: str
    page_capacity: int = 50
    max_entries: int = 20000
    seq: int = 0
    dropped_pages: int = 0
    sent: int = 0
    overflowed: bool = False
    entries: deque[_Entry] = field(default_factory=deque)
    pages: deque[_Entry] = field(default_factory=deque)
    wake: asyncio.Event = field(default_factory=asyncio.Event)

    def offer(self, kind: str, text: str) -> None:
        if self.overflowed:
            return
        entry = _Entry(kind, text)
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

    def frame(self, text: str) -> str:
        """Number the next message: ``{"seq": n, ...}``."""
        self.seq += 1
        return f'{{"seq":{self.seq},{text[1:]}' if text != "{}" else f'{{"seq":{self.seq}}}'

    async def run(self) -> None:
        """Send queued messages in order until the connection fails or overflows."""
        while True:
            await self.wake.wait()
            self.wake.clear()
            while self.entries:
                if self.overflowed:
                    return
                entry = self.entries.popleft()
                if entry.kind in DROPPABLE and self.pages and self.pages[0] is entry:
                    self.pages.popleft()
                if entry.text is None:
                    continue
                await self.send(self.frame(entry.text))
                self.sent += 1
            if self.overflowed:
                return


class Hub:
    """All connected clients."""

    def __init__(self) -> None:
        self.clients: set[Client] = set()
        self.published = 0

    def add(self, client: Client) -> None:
        self.clients.add(client)

    def remove(self, client: Client) -> None:
        self.clients.discard(client)

    def offer_all(self, kind: str, text: str) -> None:
        self.published += 1
        for client in list(self.clients):
            client.offer(kind, text)

    @property
    def dropped_pages(self) -> int:
        return sum(c.dropped_pages for c in self.clients)
