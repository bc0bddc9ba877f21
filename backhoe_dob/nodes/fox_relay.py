"""The gateway's public WebSocket endpoint: a thin relay in front of the foxglove-sdk server.

Why hand-written: the ``foxglove-sdk`` server (0.30.3, the newest on PyPI) does the whole
protocol — channels, subscriptions, parameters, services, assets, time, connection graph —
but two things of the WebSocket layer it cannot:

- **subprotocols**: its handshake accepts only ``foxglove.sdk.v1`` and answers HTTP 400 to a
  client offering ``foxglove.websocket.v1`` alone (``@foxglove/ws-protocol``'s
  ``FoxgloveClient``, foxglove_bridge < 3, Lichtblick < 1.22) or no subprotocol at all, and
  has no option for it;
- **the close handshake**: it never answers a client's close frame (the client ends 1006).

The two names denote the same protocol (the messages are the same), so the relay negotiates
what the client offers — the newest of ``foxglove.sdk.v1`` > ``foxglove.websocket.v1``, as
foxglove_bridge does; none offered is accepted and spoken as the same protocol (the documented
default, docs/frontends.md) — and opens one upstream connection per client to the SDK server
(on loopback, an ephemeral port), offering ``foxglove.sdk.v1``.  Frames are passed through
unchanged, text as text, binary as binary.  A client's close frame is answered (1000) and the
upstream connection closed; the SDK stopping closes the clients with 1001.  A client that
offers only subprotocols we do not speak gets HTTP 400 with the reason.

The SDK also drops, without a word, a client's message on a channel id the client never
advertised (``on_message_data`` is not called); the relay keeps each client's advertised
channel ids (from its ``advertise``/``unadvertise`` text frames, those with an encoding the
server supports) and reports such a message (``'message'``) instead of passing it on, so
the gateway counts it and tells the client.

The relay runs its own asyncio loop on one daemon thread.  A slow client back-pressures its
own upstream connection only (the SDK then drops that client's oldest messages).
"""
from __future__ import annotations

import asyncio
import json
import socket
import struct
import threading
from collections.abc import Callable, Sequence
from http import HTTPStatus

#: The subprotocols the relay speaks, newest first (the order of preference).
SUBPROTOCOLS = ('foxglove.sdk.v1', 'foxglove.websocket.v1')
#: What the SDK server itself requires upstream.
UPSTREAM_SUBPROTOCOL = 'foxglove.sdk.v1'
#: Largest message a client may send (teleop commands, service calls, parameter sets).
MAX_CLIENT_MESSAGE = 1 << 20


def choose_subprotocol(offered: Sequence[str]) -> str | None:
    """The newest subprotocol of :data:`SUBPROTOCOLS` that the client offers; ``None`` when it
    offers none at all (spoken as the same protocol).

    Raises
    ------
    ValueError
        The client offers subprotocols, none of them ours.
    """
    for name in SUBPROTOCOLS:
        if name in offered:
            return name
    if offered:
        raise ValueError(f'none of the offered subprotocols {", ".join(offered)} is spoken '
                         f'here; offer {" or ".join(SUBPROTOCOLS)}')
    return None


class Relay:
    """Listen on ``host:port`` and relay each client to ``ws://127.0.0.1:<upstream_port>``.

    ``on_event(kind, detail)`` is told of ``'open'`` (detail: the subprotocol or ``'none'``),
    ``'close'`` and ``'refused'`` (the reason) — for the node's log and counters.
    """

    def __init__(self, host: str, port: int, upstream_port: int,
                 on_event: Callable[[str, str], None] | None = None,
                 encodings: Sequence[str] = ('json', 'cdr')) -> None:
        from websockets.asyncio.client import connect
        from websockets.asyncio.server import serve
        self._connect = connect
        self._serve = serve
        self.upstream = f'ws://127.0.0.1:{upstream_port}'
        self.encodings = set(encodings)
        self.on_event = on_event or (lambda kind, detail: None)
        # bound here, so a taken port is an error of the caller's thread
        family = socket.AF_INET6 if ':' in host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.sock.bind((host, port))
            self.sock.listen(64)
        except OSError:
            self.sock.close()
            raise
        self.port = self.sock.getsockname()[1]
        self.loop = asyncio.new_event_loop()
        self._server = None
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name='frontend-ws-relay',
                                        daemon=True)
        self._thread.start()
        self._ready.wait(10)

    # -- the loop ----------------------------------------------------------------------------
    def _run(self) -> None:
        asyncio.set_event_loop(self.loop)
        self.loop.run_until_complete(self._start())
        self._ready.set()
        self.loop.run_forever()

    async def _start(self) -> None:
        self._server = await self._serve(
            self._handle, sock=self.sock, select_subprotocol=self._select,
            process_request=self._check_request, compression=None,
            max_size=MAX_CLIENT_MESSAGE, max_queue=64, close_timeout=1.0,
            server_header='backhoe_dob frontend')

    @staticmethod
    def _select(connection, offered: Sequence[str]) -> str | None:
        # a foreign-only offer was answered with 400 in _check_request already
        return choose_subprotocol(list(offered))

    def _check_request(self, connection, request):
        header = request.headers.get_all('Sec-WebSocket-Protocol')
        offered = [p.strip() for h in header for p in h.split(',') if p.strip()]
        try:
            choose_subprotocol(offered)
        except ValueError as exc:
            self.on_event('refused', str(exc))
            return connection.respond(HTTPStatus.BAD_REQUEST, f'{exc}\n')
        return None

    async def _handle(self, client) -> None:
        self.on_event('open', client.subprotocol or 'none')
        try:
            async with self._connect(self.upstream, subprotocols=[UPSTREAM_SUBPROTOCOL],
                                     compression=None, max_size=None, max_queue=None,
                                     ping_interval=None, close_timeout=0.2,
                                     open_timeout=5) as upstream:
                down = asyncio.ensure_future(self._pump(upstream, client))
                up = asyncio.ensure_future(self._pump(client, upstream, self._checker()))
                done, pending = await asyncio.wait({down, up},
                                                   return_when=asyncio.FIRST_COMPLETED)
                for task in pending:
                    task.cancel()
                await asyncio.gather(*pending, return_exceptions=True)
                if down in done:  # the SDK went away (stopping): tell the client so
                    await client.close(1001, 'server stopping')
        except OSError as exc:
            await client.close(1011, f'gateway unavailable: {exc}')
        finally:
            self.on_event('close', '')

    def _checker(self) -> Callable[[str | bytes], bool]:
        """A client's filter: ``False`` (and the event reported) for a message on a channel
        it has not advertised; everything else passes."""
        advertised: set[int] = set()

        def check(message: str | bytes) -> bool:
            if isinstance(message, str):
                try:
                    msg = json.loads(message)
                except ValueError:
                    return True  # the SDK answers that itself
                if not isinstance(msg, dict):
                    return True
                channels, ids = msg.get('channels'), msg.get('channelIds')
                if msg.get('op') == 'advertise' and isinstance(channels, list):
                    for ch in channels:
                        if isinstance(ch, dict) and isinstance(ch.get('id'), int) and \
                                ch.get('encoding') in self.encodings:
                            advertised.add(ch['id'])
                elif msg.get('op') == 'unadvertise' and isinstance(ids, list):
                    for cid in ids:
                        if isinstance(cid, int):
                            advertised.discard(cid)
                return True  # malformed ones: the SDK answers them itself
            if len(message) >= 5 and message[0] == 0x01:  # client MessageData
                (cid,) = struct.unpack_from('<I', message, 1)
                if cid not in advertised:
                    self.on_event('message', f'message on channel {cid}, which this client '
                                  'has not advertised')
                    return False
            return True
        return check

    @staticmethod
    async def _pump(source, sink, check: Callable[[str | bytes], bool] | None = None) -> None:
        from websockets.exceptions import ConnectionClosed
        try:
            async for message in source:
                if check is None or check(message):
                    await sink.send(message)
        except ConnectionClosed:
            pass

    # -- control -----------------------------------------------------------------------------
    def stop(self) -> None:
        """Close every client (1001) and stop listening; idempotent."""
        if not self.loop.is_running():
            return

        async def shutdown() -> None:
            if self._server is not None:
                self._server.close(close_connections=True)
                await self._server.wait_closed()

        try:
            asyncio.run_coroutine_threadsafe(shutdown(), self.loop).result(5)
        except Exception:  # noqa: BLE001 - best effort at exit
            pass
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(5)
