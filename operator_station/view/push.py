"""One browser of the operator view: the newest value of each slot, sent when it can be.

The view's producers (encoder thread, status loop, Zenoh callbacks, all through the web
server's event loop) :meth:`~BrowserClient.offer` values into named slots (``status``,
``frame``, ``model``, ``pose``, ``scene``, ``ee``); :meth:`~BrowserClient.pump` sends what is
waiting whenever the WebSocket can take it. A newer value replaces an unsent older one of the
same slot: a slow browser misses updates, it never makes them pile up.
"""

from __future__ import annotations

import asyncio

from aiohttp import web


class BrowserClient:
    """One browser's WebSocket: what it watches (``kind``), and the unsent newest value per slot.

    A value is a text (sent as a text message), bytes (a binary message) or a tuple of those,
    sent back to back (a frame's metadata, then its JPEG)."""

    def __init__(self, ws: web.WebSocketResponse) -> None:
        self.ws = ws
        self.kind = "color"
        self._pending: dict[str, object] = {}
        self.ready = asyncio.Event()

    def offer(self, slot: str, value: object) -> None:
        """Replace what is waiting in ``slot`` (loop thread)."""
        self._pending[slot] = value
        self.ready.set()

    async def pump(self) -> None:
        """Send the waiting values whenever there are new ones."""
        while not self.ws.closed:
            await self.ready.wait()
            self.ready.clear()
            pending, self._pending = self._pending, {}
            try:
                for value in pending.values():
                    for part in value if isinstance(value, tuple) else (value,):
                        if isinstance(part, str):
                            await self.ws.send_str(part)
                        else:
                            await self.ws.send_bytes(part)
            except (ConnectionError, RuntimeError):  # the browser went away; its handler cleans up
                return
