"""msgpack-rpc over TCP, the framing AirSim's rpclib speaks.

Request `[0, msgid, method, params]` -> response `[1, msgid, error, result]` (error nil on success,
else a string); notification `[2, method, params]` (no response). One thread per connection, each
with its own streaming unpacker, so messages may arrive split or several to a packet. A request whose
method or parameters are wrong gets an error response, and so does any other message whose second
element is a msgid (an array of the wrong length, an unknown type): the client learns why its call
failed. Bytes that cannot be answered (bad msgpack, no msgid to address, a response sent to the
server, an oversized message) close that connection only.
"""

from __future__ import annotations

import socket
import threading
from collections.abc import Callable, Mapping
from typing import Any

import msgpack

REQUEST, RESPONSE, NOTIFY = 0, 1, 2
MAX_MESSAGE_BYTES = 8 * 1024 * 1024  # requests are small (poses, image requests); this bounds a connection's buffer
_RECV_BYTES = 65536
_MSGID_MAX = 2**32 - 1


class RpcError(Exception):
    """Raised by a handler to send its message as the error of the response."""


Handler = Callable[..., Any]


def _pack(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def error_text(exc: BaseException) -> str:
    return str(exc) if isinstance(exc, RpcError) else f"{type(exc).__name__}: {exc}"


class RpcServer:
    """Serves `handlers` (wire method name -> callable taking the request params positionally)."""

    def __init__(self, handlers: Mapping[str, Handler], host: str = "127.0.0.1", port: int = 41451) -> None:
        self.handlers = dict(handlers)
        self._listener = socket.create_server((host, port))
        self._connections: set[socket.socket] = set()
        self._lock = threading.Lock()
        self._closed = False
        self._thread: threading.Thread | None = None

    @property
    def address(self) -> tuple[str, int]:
        host, port = self._listener.getsockname()[:2]
        return host, port

    @property
    def connection_count(self) -> int:
        with self._lock:
            return len(self._connections)

    def serve_forever(self) -> None:
        """Accept connections until `close`; each is served on its own daemon thread."""
        while True:
            try:
                conn, _ = self._listener.accept()
            except OSError:
                if self._closed:
                    return
                raise
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                if self._closed:
                    conn.close()
                    return
                self._connections.add(conn)
            threading.Thread(target=self._serve_connection, args=(conn,), daemon=True).start()

    def start(self) -> RpcServer:
        """Serve on a background daemon thread (for tests and embedding)."""
        self._thread = threading.Thread(target=self.serve_forever, name="rpc-accept", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        with self._lock:
            self._closed = True
            connections = list(self._connections)
        try:
            self._listener.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._listener.close()
        for conn in connections:
            _shutdown(conn)
        if self._thread is not None:
            self._thread.join(timeout=5)

    def __enter__(self) -> RpcServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ per connection

    def _serve_connection(self, conn: socket.socket) -> None:
        unpacker = msgpack.Unpacker(raw=False, strict_map_key=False, max_buffer_size=MAX_MESSAGE_BYTES)
        try:
            while True:
                data = conn.recv(_RECV_BYTES)
                if not data:
                    return
                try:
                    unpacker.feed(data)
                except msgpack.BufferFull:  # one message larger than any request we serve
                    return
                while True:
                    try:
                        message = next(unpacker)
                    except StopIteration:  # wait for more bytes
                        break
                    except Exception:  # malformed msgpack: this peer is not speaking msgpack-rpc
                        return
                    if not self._handle(conn, message):
                        return
        except OSError:  # peer reset or server closing
            return
        finally:
            with self._lock:
                self._connections.discard(conn)
            _shutdown(conn)

    def _handle(self, conn: socket.socket, message: Any) -> bool:
        """Dispatch one message; False when it cannot be answered and the connection must be dropped."""
        if not isinstance(message, list) or not message:
            return False
        kind = message[0]
        if kind == NOTIFY and type(kind) is int and len(message) == 3:
            self._call(message[1], message[2])
            return True
        msgid = message[1] if len(message) > 1 else None
        if type(msgid) is not int or not 0 <= msgid <= _MSGID_MAX or (kind == RESPONSE and type(kind) is int):
            return False  # nothing to address a reply to; a response is never answered (two servers would echo)
        if kind == REQUEST and type(kind) is int and len(message) == 4:
            error, result = self._call(message[2], message[3])
        else:
            got = f"type {kind}" if type(kind) is int else f"a {type(kind).__name__} type"  # not echoed: it may be big
            error, result = (f"invalid message: a request is [0, msgid, method, params], got {got} "
                             f"with {len(message)} elements"), None
        try:
            payload = _pack([RESPONSE, msgid, error, result])
        except Exception as exc:  # a handler returned something msgpack cannot carry
            payload = _pack([RESPONSE, msgid, f"result cannot be encoded: {error_text(exc)}", None])
        conn.sendall(payload)
        return True

    def _call(self, method: Any, params: Any) -> tuple[str | None, Any]:
        if not isinstance(method, str):
            return f"invalid request: method name must be a string, got {type(method).__name__}", None
        if not isinstance(params, list):
            return f"invalid request: params must be an array, got {type(params).__name__}", None
        handler = self.handlers.get(method)
        if handler is None:
            return f"rpc method not found: {method!r}", None
        try:
            return None, handler(*params)
        except Exception as exc:
            return f"{method}: {error_text(exc)}", None


def _shutdown(conn: socket.socket) -> None:
    try:
        conn.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass
    conn.close()
