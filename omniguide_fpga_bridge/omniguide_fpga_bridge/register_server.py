"""The register map over TCP: the lwIP socket of Section 4.2, on 127.0.0.1 by default.

Framing and semantics live in omniguide_core.sopc (request_frame_length, handle_request); this
is only the socket loop. A client whose address is not on the allow-list is closed at accept and
counted (``refused_clients``); by default only loopback clients are served. A malformed frame gets an error response and the connection is closed
(the stream cannot be re-synchronised after a bad magic or op); a client that goes quiet
mid-frame is dropped after ``idle_timeout_s``; at most ``max_clients`` connections at once.
"""
from __future__ import annotations

import socket
import socketserver
import threading

from omniguide_core.sopc.client_allow_list import ClientAllowList
from omniguide_core.sopc.protocol import ProtocolError, encode_response, handle_request, request_frame_length
from omniguide_core.sopc.registers import ErrorCode, RegisterMap


class RegisterServer:
    def __init__(self, registers: RegisterMap, lock: threading.Lock, host: str = "127.0.0.1", port: int = 0,
                 idle_timeout_s: float = 5.0, max_clients: int = 16,
                 allow: ClientAllowList | None = None) -> None:
        self.registers = registers
        self.lock = lock
        self.idle_timeout_s = idle_timeout_s
        self.slots = threading.BoundedSemaphore(max_clients)
        self.allow = allow or ClientAllowList(["127.0.0.1"])
        self.refused_clients = 0   # written by the accept thread only
        outer = self

        class Handler(socketserver.BaseRequestHandler):
            def handle(self) -> None:
                if not outer.slots.acquire(blocking=False):
                    return  # too many clients: close at once
                try:
                    outer.serve_connection(self.request)
                finally:
                    outer.slots.release()

        class Server(socketserver.ThreadingTCPServer):
            daemon_threads = True
            allow_reuse_address = True

            def verify_request(self, request, client_address) -> bool:
                return outer.admit(client_address[0])

        self.server = Server((host, port), Handler)
        self.thread = threading.Thread(target=self.server.serve_forever, name="register-server", daemon=True)

    @property
    def address(self) -> tuple[str, int]:
        return self.server.server_address[:2]

    def admit(self, client: str) -> bool:
        """Whether to serve ``client``; a refusal is counted (socketserver then closes it)."""
        if self.allow.admits(client):
            return True
        self.refused_clients += 1
        return False

    def start(self) -> None:
        self.thread.start()

    def stop(self) -> None:
        self.server.shutdown()
        self.server.server_close()

    def serve_connection(self, conn: socket.socket) -> None:
        conn.settimeout(self.idle_timeout_s)
        buffer = b""
        while True:
            try:
                chunk = conn.recv(4096)
            except (socket.timeout, OSError):
                return
            if not chunk:
                return
            buffer += chunk
            while buffer:
                try:
                    length = request_frame_length(buffer)
                except ProtocolError as exc:
                    self._send(conn, encode_response(buffer[2] if len(buffer) > 2 else 0, 0, exc.code))
                    return
                if length is None or len(buffer) < length:
                    break
                frame, buffer = buffer[:length], buffer[length:]
                with self.lock:
                    response = handle_request(self.registers, frame)
                if not self._send(conn, response):
                    return

    @staticmethod
    def _send(conn: socket.socket, data: bytes) -> bool:
        try:
            conn.sendall(data)
            return True
        except OSError:
            return False


__all__ = ["RegisterServer", "ErrorCode"]
