"""A TCP server on 127.0.0.1 for the link tests' stand-ins (a relay, a fake dock): start on a free port, close."""

from __future__ import annotations

import asyncio


class LoopbackServer:
    """Serves ``_serve(reader, writer)`` (the subclass's) on 127.0.0.1 at a port the OS picks."""

    _server: asyncio.base_events.Server | None = None

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        raise NotImplementedError

    async def start(self) -> int:
        """Listen; returns the port."""
        self._server = await asyncio.start_server(self._serve, "127.0.0.1", 0)
        return int(self._server.sockets[0].getsockname()[1])

    async def close(self) -> None:
        """Stop listening (safe twice, and before start)."""
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
