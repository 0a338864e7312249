"""A small hub for LCM's `tcpq` provider, bound to 127.0.0.1 only: processes on this machine talk
through it, and nothing leaves the machine.

LCM's tcpq client (lcm/lcm_tcpq.c) connects to one TCP server and sends it its subscriptions
and its publishes; the server relays each publish to every client subscribed to a matching
channel. The wire format, every integer a big-endian uint32:

- handshake: the client sends MAGIC_CLIENT, VERSION; the server answers MAGIC_SERVER, VERSION;
- client → hub: SUBSCRIBE or UNSUBSCRIBE, len, channel (an anchored regular expression), or
  PUBLISH, len, channel, len, payload;
- hub → client: PUBLISH, len, channel, len, payload.

The hub sets TCP_NODELAY on every connection and TCP_QUICKACK after every read: without them a
publish (five small writes from the client) waits on Nagle's algorithm and delayed ACKs, and a
round trip took about 50 ms instead of 1 ms (docs/real_robot.md).
"""

import re
import selectors
import signal
import socket
import struct
import threading
import time
from contextlib import contextmanager

from drake_prioctl.errors import ConfigError

MAGIC_SERVER = 0x287617FA
MAGIC_CLIENT = 0x287617FB
VERSION = 0x0100
PUBLISH, SUBSCRIBE, UNSUBSCRIBE = 1, 2, 3
HOST = "127.0.0.1"  # the only address the hub binds to or connects to
_U32 = struct.Struct(">I")


def check_port(port, field: str = "--port") -> int:
    """The TCP port as an int, or a ConfigError naming `field`."""
    if isinstance(port, bool) or not isinstance(port, int) or not 1024 <= port <= 65535:
        raise ConfigError(field, port, "a TCP port in [1024, 65535]")
    return port


def hub_answers(port: int, timeout: float = 0.5) -> bool:
    """Whether a tcpq hub answers the handshake at 127.0.0.1:`port`.

    DrakeLcm("tcpq://…") does not fail without a hub: LCM prints "Unable to connect" on stderr,
    keeps the URL, and delivers each process's messages to itself only. Asking first turns that
    into one clear line before anything starts. The probe subscribes to nothing, so it does not
    count as a client the hub waits for.
    """
    try:
        with socket.create_connection((HOST, port), timeout=timeout) as sock:
            sock.sendall(_U32.pack(MAGIC_CLIENT) + _U32.pack(VERSION))
            reply = b""
            while len(reply) < 8:
                chunk = sock.recv(8 - len(reply))
                if not chunk:
                    return False
                reply += chunk
    except OSError:
        return False
    return _U32.unpack(reply[:4])[0] == MAGIC_SERVER


class _Client:
    """One connection: what it has sent that is not parsed yet, what waits to be written to
    it, and its subscriptions."""

    def __init__(self, sock: socket.socket):
        self.sock = sock
        self.inbox = bytearray()
        self.outbox = bytearray()
        self.greeted = False
        self.patterns: dict[str, re.Pattern] = {}
        self.subscribed = False  # ever: an LCM client, not a probe

    def wants(self, channel: str) -> bool:
        return any(p.fullmatch(channel) for p in self.patterns.values())


class LcmHub:
    """The hub: `serve()` relays until told to stop (`stop()`, SIGINT, SIGTERM), or until its
    clients are gone — once a client has subscribed, the hub ends `linger` seconds after the
    last subscribed client leaves — or after `idle_timeout` seconds with no client at all."""

    def __init__(self, port: int, *, linger: float = 1.0, idle_timeout: float = 60.0):
        self.port = check_port(port)
        self.linger = float(linger)
        self.idle_timeout = float(idle_timeout)
        self.relayed = 0
        self.clients_served = 0
        self.reason = ""
        self.ever_subscribed = False
        self._stop = threading.Event()
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._listener.bind((HOST, self.port))
        except OSError as e:
            self._listener.close()
            raise ConfigError("--port", port, f"a free port on {HOST} ({e.strerror})") from e
        self._listener.listen(16)
        self._listener.setblocking(False)
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._listener, selectors.EVENT_READ, None)
        self._clients: dict[socket.socket, _Client] = {}

    def stop(self) -> None:
        self._stop.set()

    def serve(self) -> str:
        """Relay until the hub ends; returns why it ended."""
        started = time.monotonic()
        alone_since = None
        try:
            while not self._stop.is_set():
                for key, events in self._selector.select(timeout=0.05):
                    if key.data is None:
                        self._accept()
                    else:
                        self._service(key.data, events)
                now = time.monotonic()
                live = [c for c in self._clients.values() if c.subscribed]
                ever = self.ever_subscribed
                if ever and not live:
                    alone_since = alone_since or now
                    if now - alone_since >= self.linger:
                        self.reason = "its clients are gone"
                        break
                else:
                    alone_since = None
                if not ever and now - started >= self.idle_timeout:
                    self.reason = f"no client in {self.idle_timeout:g} s"
                    break
            else:
                self.reason = "told to stop"
        finally:
            self.close()
        return self.reason

    def close(self) -> None:
        for client in list(self._clients.values()):
            self._drop(client)
        self._selector.close()
        self._listener.close()

    def _accept(self) -> None:
        try:
            sock, _ = self._listener.accept()
        except BlockingIOError:
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        client = _Client(sock)
        self._clients[sock] = client
        self._selector.register(sock, selectors.EVENT_READ, client)

    def _drop(self, client: _Client) -> None:
        self._clients.pop(client.sock, None)
        try:
            self._selector.unregister(client.sock)
        except (KeyError, ValueError):
            pass
        client.sock.close()

    def _service(self, client: _Client, events: int) -> None:
        if events & selectors.EVENT_WRITE:
            self._flush(client)
        if not events & selectors.EVENT_READ or client.sock not in self._clients:
            return
        try:
            data = client.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self._drop(client)
            return
        # Linux clears QUICKACK after a while: set it after every read, so that the client's
        # next small write is acknowledged at once and its Nagle wait is one loopback round trip.
        if hasattr(socket, "TCP_QUICKACK"):
            client.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_QUICKACK, 1)
        client.inbox += data
        try:
            self._parse(client)
        except ValueError:  # not an LCM tcpq client
            self._drop(client)

    def _parse(self, client: _Client) -> None:
        box = client.inbox
        while True:
            if not client.greeted:
                if len(box) < 8:
                    return
                if _U32.unpack_from(box, 0)[0] != MAGIC_CLIENT:
                    raise ValueError("bad magic")
                del box[:8]
                client.greeted = True
                self.clients_served += 1
                self._send(client, _U32.pack(MAGIC_SERVER) + _U32.pack(VERSION))
                continue
            if len(box) < 8:
                return
            kind, size = _U32.unpack_from(box, 0)[0], _U32.unpack_from(box, 4)[0]
            if kind in (SUBSCRIBE, UNSUBSCRIBE):
                if len(box) < 8 + size:
                    return
                channel = bytes(box[8 : 8 + size]).decode()
                del box[: 8 + size]
                if kind == SUBSCRIBE:
                    client.patterns[channel] = re.compile(channel)
                    client.subscribed = self.ever_subscribed = True
                else:
                    client.patterns.pop(channel, None)
            elif kind == PUBLISH:
                if len(box) < 12 + size:
                    return
                end = 8 + size
                length = _U32.unpack_from(box, end)[0]
                if len(box) < end + 4 + length:
                    return
                channel = bytes(box[8:end]).decode()
                frame = bytes(box[: end + 4 + length])
                del box[: end + 4 + length]
                self._relay(channel, frame)
            else:
                raise ValueError(f"message type {kind}")

    def _relay(self, channel: str, frame: bytes) -> None:
        """`frame` (PUBLISH, channel, payload as received) to every client subscribed to
        `channel` — the publisher too, as LCM delivers a process's own messages to it."""
        self.relayed += 1
        for client in list(self._clients.values()):
            if client.greeted and client.wants(channel):
                self._send(client, frame)

    def _send(self, client: _Client, data: bytes) -> None:
        client.outbox += data
        self._flush(client)

    def _flush(self, client: _Client) -> None:
        if client.sock not in self._clients:
            return
        try:
            sent = client.sock.send(client.outbox) if client.outbox else 0
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError:
            self._drop(client)
            return
        del client.outbox[:sent]
        # A slow reader keeps its backlog here and the hub waits to write it, without blocking
        # the others.
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if client.outbox else 0)
        self._selector.modify(client.sock, events, client)


@contextmanager
def stop_on_signals(hub: LcmHub):
    """SIGINT and SIGTERM tell `hub` to stop (in the main thread; elsewhere nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    for sig in previous:
        signal.signal(sig, lambda signum, frame: hub.stop())
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
