"""Live pose streams for a robot controller: JSON lines over TCP, or ZeroMQ PUB.

The tracker must never wait for a consumer: :meth:`PoseServer.publish` only appends the record
to each client's own bounded queue and returns. A per-client sender thread drains the queue
onto the socket; when a client reads too slowly its queue fills and its *oldest* record is
dropped (a controller wants the newest pose, not a backlog). Every record a client receives
carries ``"dropped"``, the number of records that client has lost so far, and
``"sent_unix_s"``, the host's Unix time when it was sent (s).

Wire format (TCP): UTF-8 JSON lines. First the header object of
:func:`holopose.track.sinks.json_header` (format, units, columns, plus ``"extra"``: the units of
``dropped`` and ``sent_unix_s``), then one object per record with the keys of
:data:`~holopose.track.records.POSE_COLUMNS` plus ``dropped`` and ``sent_unix_s``; NaN fields
are ``null``. Any language reads it with a line reader and a JSON parser; in Python,
:func:`iter_stream`.
"""
from __future__ import annotations

import json
import selectors
import socket
import threading
import time
from collections import deque
from collections.abc import Iterator, Mapping
from typing import Any

from holopose.track.priority import check_priority, set_fifo
from holopose.track.records import FORMAT, READABLE_FORMATS
from holopose.track.sinks import decode_json_record, json_header, json_record

__all__ = ["PoseServer", "ZmqPublisher", "iter_stream", "stream_header"]

_EXTRA_UNITS = {"dropped": "", "sent_unix_s": "s"}


def stream_header() -> dict[str, Any]:
    """The header object a :class:`PoseServer` sends to each client first."""
    return {**json_header(), "extra": dict(_EXTRA_UNITS)}


def _check_count(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return value


class _Client:
    """One connected client: its bounded queue, counters and sender thread."""

    def __init__(self, sock: socket.socket, peer: str, queue_size: int,
                 realtime_priority: int | None = None):
        self.sock = sock
        self.realtime_priority = realtime_priority
        self.realtime_refused = ""
        self.peer = peer
        self.queue: deque[dict[str, Any]] = deque()
        self.queue_size = queue_size
        self.cond = threading.Condition()
        self.sent = 0
        self.dropped = 0
        self.connected = True
        self.finishing = False  # send what is queued, then stop
        self.aborting = False   # stop now
        self.thread = threading.Thread(target=self._run, name=f"holopose-pose-{peer}",
                                       daemon=True)

    def offer(self, record: dict[str, Any]) -> None:
        with self.cond:
            if not self.connected or self.finishing:
                return
            if len(self.queue) >= self.queue_size:
                self.queue.popleft()
                self.dropped += 1
            self.queue.append(record)
            self.cond.notify()

    def _run(self) -> None:
        if self.realtime_priority is not None:
            self.realtime_refused = set_fifo(self.realtime_priority)
        try:
            self.sock.sendall((json.dumps(stream_header()) + "\n").encode())
            while True:
                with self.cond:
                    while not self.queue and not (self.finishing or self.aborting):
                        self.cond.wait()
                    if self.aborting or not self.queue:
                        break
                    record = self.queue.popleft()
                    dropped = self.dropped
                line = json.dumps({**record, "dropped": dropped, "sent_unix_s": time.time()},
                                  allow_nan=False) + "\n"
                # Blocks while the client does not read; publish() goes on meanwhile.
                self.sock.sendall(line.encode())
                with self.cond:
                    self.sent += 1
        except OSError:
            pass  # the client went away, or close() shut the socket to unblock sendall
        finally:
            with self.cond:
                self.connected = False
                self.queue.clear()
            try:
                self.sock.close()
            except OSError:
                pass

    def stats(self) -> dict[str, Any]:
        with self.cond:
            out = {"peer": self.peer, "sent": self.sent, "dropped": self.dropped,
                   "queued": len(self.queue), "connected": self.connected}
            if self.realtime_priority is not None:
                out["realtime_refused"] = self.realtime_refused
            return out


class PoseServer:
    """Serves pose records as JSON lines over TCP to any number of clients.

    Args:
        host: address to bind; the default 127.0.0.1 serves this machine only. Give another
            address (e.g. "0.0.0.0") explicitly to serve a controller on the network.
        port: TCP port; 0 picks a free one (see :attr:`address`).
        queue_size: records kept per client while it is slow; beyond that its oldest record
            is dropped and its drop count grows.
        send_buffer_bytes: kernel send buffer per client socket (SO_SNDBUF), bytes, or None for
            the OS default. Small keeps a slow client's backlog (and so its latency) small, as
            records then wait in the queue, where the oldest are dropped, not in the kernel.
        realtime_priority: each client's sender thread at Linux ``SCHED_FIFO`` with this
            priority (1..49, :mod:`holopose.track.priority`; as the tracker's), so that a
            pose is sent as soon as it is published; None: the normal policy. A refusal
            leaves the thread at the normal policy and the reason in that client's
            :meth:`stats` (``realtime_refused``).

    Records published before a client connects are not replayed to it. Use as a context
    manager (``with PoseServer() as server:``), or call :meth:`start` and :meth:`close`.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0, queue_size: int = 64, *,
                 send_buffer_bytes: int | None = 65536,
                 realtime_priority: int | None = None):
        self.realtime_priority = check_priority(realtime_priority)
        if not isinstance(host, str) or not host:
            raise ValueError(f"host must be an address string such as '127.0.0.1', got {host!r}")
        self.host = host
        self.port = _check_count("port", port, 0)
        if self.port > 65535:
            raise ValueError(f"port must be in [0, 65535], got {port}")
        self.queue_size = _check_count("queue_size", queue_size, 1)
        self.send_buffer_bytes = (None if send_buffer_bytes is None
                                  else _check_count("send_buffer_bytes", send_buffer_bytes, 1))
        self._lock = threading.Condition()
        self._clients: list[_Client] = []
        self._listener: socket.socket | None = None
        self._wake: tuple[socket.socket, socket.socket] | None = None
        self._accept_thread: threading.Thread | None = None
        self._closed = False
        self.published = 0

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> "PoseServer":
        """Bind, listen and start accepting clients in a background thread."""
        if self._closed:
            raise RuntimeError("this PoseServer is closed; make a new one")
        if self._listener is not None:
            return self
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        try:
            listener = socket.create_server((self.host, self.port), family=family)
        except OSError as exc:
            raise OSError(exc.errno, f"cannot listen on {self.host}:{self.port} ({exc.strerror}); "
                          f"is the port in use?") from exc
        listener.setblocking(False)
        self._listener = listener
        self._wake = socket.socketpair()
        self._accept_thread = threading.Thread(target=self._accept_loop,
                                               name="holopose-pose-accept", daemon=True)
        self._accept_thread.start()
        return self

    def close(self, timeout_s: float = 1.0) -> None:
        """Stop accepting, give each client up to ``timeout_s`` s to receive what is queued,
        then disconnect everyone and stop every thread."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            clients = list(self._clients)
        if self._wake is not None:
            try:
                self._wake[1].send(b"x")
            except OSError:
                pass
        if self._accept_thread is not None:
            self._accept_thread.join()
        for c in clients:
            with c.cond:
                c.finishing = True
                c.cond.notify()
        deadline = time.monotonic() + max(0.0, timeout_s)
        for c in clients:
            c.thread.join(max(0.0, deadline - time.monotonic()))
        for c in clients:
            if c.thread.is_alive():
                with c.cond:
                    c.aborting = True
                    c.cond.notify()
                try:  # unblocks a sendall to a client that stopped reading
                    c.sock.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
                c.thread.join()
        for s in (self._listener, *(self._wake or ())):
            if s is not None:
                s.close()

    def __enter__(self) -> "PoseServer":
        return self.start()

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()

    @property
    def address(self) -> tuple[str, int]:
        """(host, port) the server listens on (the real port when 0 was asked for)."""
        if self._listener is None:
            raise RuntimeError("the server is not started; call start() first")
        host, port = self._listener.getsockname()[:2]
        return host, port

    # ------------------------------------------------------------------ clients
    def _accept_loop(self) -> None:
        assert self._listener is not None and self._wake is not None
        with selectors.DefaultSelector() as sel:
            sel.register(self._listener, selectors.EVENT_READ)
            sel.register(self._wake[0], selectors.EVENT_READ)
            while True:
                for key, _ in sel.select():
                    if key.fileobj is self._wake[0]:
                        return
                    try:
                        conn, addr = self._listener.accept()
                    except OSError:
                        continue  # the connection went away before we took it
                    self._add(conn, addr)

    def _add(self, conn: socket.socket, addr: Any) -> None:
        conn.setblocking(True)
        try:
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if self.send_buffer_bytes is not None:
                conn.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, self.send_buffer_bytes)
        except OSError:
            pass  # an option the platform lacks changes latency, not correctness
        client = _Client(conn, f"{addr[0]}:{addr[1]}", self.queue_size,
                         self.realtime_priority)
        with self._lock:
            if self._closed:
                conn.close()
                return
            self._clients.append(client)
            client.thread.start()
            self._lock.notify_all()

    def wait_for_clients(self, n: int = 1, timeout_s: float = 5.0) -> bool:
        """Wait until at least ``n`` clients are connected, at most ``timeout_s`` s; True if
        they are (e.g. to start tracking once the controller listens)."""
        with self._lock:
            return self._lock.wait_for(lambda: self.clients >= n, timeout=timeout_s)

    @property
    def clients(self) -> int:
        """Number of clients connected now."""
        return sum(1 for c in self._clients if c.connected)

    # ------------------------------------------------------------------ publishing
    def publish(self, record: Mapping[str, Any]) -> None:
        """Queue a pose record for every connected client; never waits for a client.

        Args:
            record: a dict with exactly the keys of POSE_COLUMNS (ValueError otherwise).
        """
        message = json_record(record, self.published)
        with self._lock:
            if self._closed:
                raise RuntimeError("this PoseServer is closed")
            clients = [c for c in self._clients if c.connected]
            self.published += 1
        for c in clients:
            c.offer(message)

    def stats(self) -> list[dict[str, Any]]:
        """Per client, in connection order (disconnected ones included): ``peer``
        ("host:port"), ``sent`` and ``dropped`` record counts, ``queued`` (waiting now),
        ``connected``, and with a ``realtime_priority`` ``realtime_refused`` (why its sender
        thread did not get it; "" when it did)."""
        with self._lock:
            clients = list(self._clients)
        return [c.stats() for c in clients]


# --------------------------------------------------------------------------- client helper
def iter_stream(host: str, port: int, timeout_s: float = 5.0) -> Iterator[dict[str, Any]]:
    """Connect to a :class:`PoseServer` and yield its records as dicts (NaN for null fields,
    plus ``dropped`` and ``sent_unix_s``), until the server closes the connection.

    Args:
        host: the server's host name or address.
        port: the server's TCP port.
        timeout_s: longest wait for the connection and for each line, s; ``TimeoutError``
            past it.

    Raises:
        ValueError: the server's first line is not a holopose pose-stream header.
    """
    with socket.create_connection((host, port), timeout=timeout_s) as sock:
        with sock.makefile("r", encoding="utf-8", newline="\n") as lines:
            first = lines.readline()
            try:
                header = json.loads(first)
            except json.JSONDecodeError:
                header = None
            if not isinstance(header, dict) or header.get("format") not in READABLE_FORMATS:
                raise ValueError(f"{host}:{port} did not start with a {FORMAT} header object; "
                                 f"got {first[:80]!r}")
            for line in lines:
                if not line.endswith("\n"):
                    return  # the server closed in the middle of a line
                yield decode_json_record(json.loads(line))


# --------------------------------------------------------------------------- ZeroMQ
class ZmqPublisher:
    """Publishes pose records on a ZeroMQ PUB socket, one JSON message per record.

    ``pyzmq`` is optional: ``pip install holopose[stream]``.

    Args:
        endpoint: where to bind, e.g. "tcp://127.0.0.1:5556" (this machine only, the default)
            or "tcp://127.0.0.1:*" for a free port (see :attr:`endpoint`).
        hwm: send high-water mark, messages queued per subscriber.

    Each message is a record as in :class:`PoseServer` (with ``dropped`` and ``sent_unix_s``);
    there is no header message, since a subscriber that joins late would miss it: the units are
    those of :data:`~holopose.track.records.POSE_UNITS`. Sends never block; a send ZeroMQ
    refuses (``zmq.Again``) counts as dropped. Note that a PUB socket also discards messages for
    a subscriber past its high-water mark without telling the sender. Not thread-safe: publish
    from one thread.
    """

    def __init__(self, endpoint: str = "tcp://127.0.0.1:5556", hwm: int = 64):
        zmq = _import_zmq()
        if not isinstance(endpoint, str) or "://" not in endpoint:
            raise ValueError(f"endpoint must be a ZeroMQ address such as "
                             f"'tcp://127.0.0.1:5556', got {endpoint!r}")
        hwm = _check_count("hwm", hwm, 1)
        self._zmq = zmq
        self._ctx = zmq.Context()  # our own context: no process-wide singleton
        self._sock = self._ctx.socket(zmq.PUB)
        self._sock.setsockopt(zmq.SNDHWM, hwm)
        self._sock.setsockopt(zmq.LINGER, 0)
        try:
            self._sock.bind(endpoint)
        except zmq.ZMQError as exc:
            self._sock.close()
            self._ctx.term()
            raise OSError(f"cannot bind a ZeroMQ PUB socket to {endpoint} ({exc})") from exc
        self.endpoint: str = self._sock.getsockopt_string(zmq.LAST_ENDPOINT)
        self.sent = 0
        self.dropped = 0
        self._closed = False

    def publish(self, record: Mapping[str, Any]) -> bool:
        """Send one record without blocking; False if ZeroMQ refused it (counted as dropped)."""
        if self._closed:
            raise RuntimeError("this ZmqPublisher is closed")
        message = json.dumps({**json_record(record), "dropped": self.dropped,
                              "sent_unix_s": time.time()}, allow_nan=False)
        try:
            self._sock.send_string(message, flags=self._zmq.NOBLOCK)
        except self._zmq.Again:
            self.dropped += 1
            return False
        self.sent += 1
        return True

    def stats(self) -> dict[str, int]:
        """``sent`` and ``dropped`` message counts."""
        return {"sent": self.sent, "dropped": self.dropped}

    def close(self) -> None:
        """Close the socket (queued messages are discarded) and the context."""
        if self._closed:
            return
        self._closed = True
        self._sock.close(linger=0)
        self._ctx.term()

    def __enter__(self) -> "ZmqPublisher":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()


def _import_zmq() -> Any:
    try:
        import zmq
    except ImportError as exc:
        raise ImportError("ZmqPublisher needs pyzmq: pip install holopose[stream]") from exc
    return zmq
