"""A loopback relay in front of the foxglove-sdk server that also accepts the ``foxglove.websocket.v1``
subprotocol.

foxglove-sdk (0.30) serves only ``foxglove.sdk.v1`` and answers a WebSocket handshake offering only
``foxglove.websocket.v1`` (Foxglove Studio and Lichtblick releases before the rename,
``@foxglove/ws-protocol`` clients, foxglove_bridge 0.8-era tools) with HTTP 400. The two names carry
the same protocol today (Foxglove renamed it when the SDK replaced ws-protocol), so the relay renames
the offer on the way in and the server's choice on the way out, then copies bytes both ways.
``Sec-WebSocket-Accept`` depends only on the key, so the handshake stays valid.
"""

from __future__ import annotations

import logging
import socket
import threading

__all__ = ["SubprotocolRelay", "SDK_PROTOCOL", "LEGACY_PROTOCOL"]

log = logging.getLogger(__name__)

SDK_PROTOCOL = "foxglove.sdk.v1"
LEGACY_PROTOCOL = "foxglove.websocket.v1"
HEADER_LIMIT = 65536
HEADER_NAME = b"sec-websocket-protocol"


def _read_head(sock: socket.socket) -> tuple[bytes, bytes]:
    """The HTTP head (through the blank line) and whatever arrived after it."""
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(4096)
        if not chunk or len(data) > HEADER_LIMIT:
            raise ConnectionError("no complete HTTP head")
        data += chunk
    end = data.index(b"\r\n\r\n") + 4
    return data[:end], data[end:]


def _rename_protocol(head: bytes, rename: dict[str, str]) -> tuple[bytes, bool]:
    """``head`` with the Sec-WebSocket-Protocol values renamed; True when a legacy-only offer was renamed."""
    lines = head.split(b"\r\n")
    renamed = False
    for i, line in enumerate(lines):
        name, sep, value = line.partition(b":")
        if not sep or name.strip().lower() != HEADER_NAME:
            continue
        offered = [p.strip() for p in value.decode("latin-1").split(",") if p.strip()]
        if any(p in rename for p in offered) and not any(p in rename.values() for p in offered):
            lines[i] = name + b": " + ", ".join(rename.get(p, p) for p in offered).encode("latin-1")
            renamed = True
    return b"\r\n".join(lines), renamed


def _pump(source: socket.socket, sink: socket.socket) -> None:
    try:
        while chunk := source.recv(65536):
            sink.sendall(chunk)
    except OSError:
        pass
    finally:
        for sock, how in ((sink, socket.SHUT_WR), (source, socket.SHUT_RD)):
            try:
                sock.shutdown(how)
            except OSError:
                pass


class SubprotocolRelay:
    """Listens on ``host:port`` (0: a free port) and relays each connection to ``127.0.0.1:upstream_port``."""

    def __init__(self, upstream_port: int, host: str = "127.0.0.1", port: int = 0):
        self.upstream_port = int(upstream_port)
        self._listener = socket.create_server((host, int(port)))
        self.port = int(self._listener.getsockname()[1])
        self._sockets: set[socket.socket] = set()
        self._lock = threading.Lock()
        self._closed = False
        threading.Thread(target=self._accept, name="foxglove-relay", daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                client, _ = self._listener.accept()
            except OSError:
                return
            threading.Thread(target=self._serve, args=(client,), name="foxglove-relay-conn", daemon=True).start()

    def _serve(self, client: socket.socket) -> None:
        upstream = None
        try:
            head, rest = _read_head(client)
            head, legacy = _rename_protocol(head, {LEGACY_PROTOCOL: SDK_PROTOCOL})
            upstream = socket.create_connection(("127.0.0.1", self.upstream_port), timeout=10)
            upstream.settimeout(None)
            with self._lock:
                if self._closed:
                    raise ConnectionError("relay closed")
                self._sockets.update((client, upstream))
            upstream.sendall(head + rest)
            answer, more = _read_head(upstream)
            if legacy:
                answer, _ = _rename_protocol(answer, {SDK_PROTOCOL: LEGACY_PROTOCOL})
            client.sendall(answer + more)
        except OSError as error:
            log.debug("foxglove relay: dropping a connection: %s", error)
            for sock in (client, upstream):
                if sock is not None:
                    sock.close()
            return
        threading.Thread(target=_pump, args=(upstream, client), daemon=True).start()
        _pump(client, upstream)

    def close(self) -> None:
        with self._lock:
            self._closed = True
            sockets = list(self._sockets)
        self._listener.close()
        for sock in sockets:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            sock.close()
