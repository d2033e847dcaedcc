"""Live pose streams: the TCP JSON-lines server (drops for slow clients, never blocks the
tracker), its client helper, and the ZeroMQ publisher."""
import itertools
import json
import math
import socket
import sys
import threading

import pytest

from holopose.track.records import FORMAT, POSE_COLUMNS, blank_record
from holopose.track.stream import PoseServer, ZmqPublisher, iter_stream

JOIN_S = 60  # generous guards that turn a hang into a failure; no timing is asserted


def record(k: int) -> dict:
    rec = blank_record(k, k * 0.01, "track")
    rec.update(x_um=1000.0 + k, y_um=-5.0, z_um=0.5 * k, alpha_rad=0.05, decoded=1,
               sigma_xy_um=0.01, sigma_z_um=0.1, time_ms=3.0)
    return rec


def run_in_thread(fn):
    out: dict = {}

    def target():
        try:
            out["value"] = fn()
        except BaseException as exc:  # re-raised in the test thread
            out["error"] = exc

    t = threading.Thread(target=target, daemon=True)
    t.start()
    return t, out


def finish(t, out):
    t.join(JOIN_S)
    assert not t.is_alive(), "the thread did not finish"
    if "error" in out:
        raise out["error"]
    return out.get("value")


def test_binds_to_localhost_by_default():
    with PoseServer() as server:
        host, port = server.address
        assert host == "127.0.0.1" and port > 0
    with pytest.raises(RuntimeError, match="not started"):
        PoseServer().address
    with pytest.raises(ValueError, match="queue_size"):
        PoseServer(queue_size=0)


def test_a_client_receives_every_record_in_order():
    n = 50
    with PoseServer(queue_size=1000) as server:
        host, port = server.address
        t, out = run_in_thread(lambda: list(itertools.islice(iter_stream(host, port, 20), n)))
        assert server.wait_for_clients(1, timeout_s=JOIN_S)
        lost = blank_record(n - 1, 0.49, "lost")
        for k in range(n - 1):
            server.publish(record(k))
        server.publish(lost)
        got = finish(t, out)
    assert [r["frame"] for r in got] == list(range(n))
    assert all(r["dropped"] == 0 and isinstance(r["sent_unix_s"], float) for r in got)
    assert set(POSE_COLUMNS) <= set(got[0])
    assert got[3]["x_um"] == 1003.0 and got[3]["mode"] == "track"
    assert math.isnan(got[-1]["x_um"]) and got[-1]["mode"] == "lost"   # null -> NaN
    (stats,) = server.stats()
    assert stats["sent"] == n and stats["dropped"] == 0 and server.published == n


def test_a_stalled_client_loses_records_and_never_blocks_publish():
    n = 3000
    with PoseServer(queue_size=4, send_buffer_bytes=4096) as server:
        stalled = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        stalled.connect(server.address)
        try:
            assert server.wait_for_clients(1, timeout_s=JOIN_S)
            # Every publish returns while the stalled client has read nothing at all.
            finish(*run_in_thread(lambda: [server.publish(record(k)) for k in range(n)]))
            (stats,) = server.stats()
            assert stats["dropped"] > 0
            # Each record is sent, dropped, queued, or (at most one) inside a blocked send.
            accounted = stats["sent"] + stats["dropped"] + stats["queued"]
            assert n - 1 <= accounted <= n
            assert stats["queued"] <= 4

            # The client wakes up and reads: it learns how many records it lost.
            stalled.settimeout(JOIN_S)
            lines = stalled.makefile("r", encoding="utf-8")
            header = json.loads(lines.readline())
            assert header["format"] == FORMAT and header["extra"]["dropped"] == ""
            server.publish(record(n))
            received = []
            for line in lines:
                received.append(json.loads(line))
                if received[-1]["frame"] == n:
                    break
            (stats,) = server.stats()
            assert received[-1]["dropped"] == stats["dropped"] > 0
            assert len(received) + stats["dropped"] == n + 1
            frames = [r["frame"] for r in received]
            assert frames == sorted(frames)               # what arrives is in order
            drops_seen = [r["dropped"] for r in received]
            assert drops_seen == sorted(drops_seen)
        finally:
            stalled.close()


def test_close_does_not_hang_on_a_stalled_client():
    server = PoseServer(queue_size=2, send_buffer_bytes=4096).start()
    stalled = socket.create_connection(server.address)
    try:
        assert server.wait_for_clients(1, timeout_s=JOIN_S)
        for k in range(2000):
            server.publish(record(k))
        finish(*run_in_thread(lambda: server.close(timeout_s=0.05)))
        assert server.clients == 0
        with pytest.raises(RuntimeError, match="closed"):
            server.publish(record(0))
    finally:
        stalled.close()


def test_publish_refuses_a_bad_record():
    with PoseServer() as server:
        with pytest.raises(ValueError, match="missing"):
            server.publish({"frame": 0})


def test_zmq_publisher():
    zmq = pytest.importorskip("zmq")
    with ZmqPublisher("tcp://127.0.0.1:*", hwm=16) as pub:
        assert pub.endpoint.startswith("tcp://127.0.0.1:")
        ctx = zmq.Context()
        sub = ctx.socket(zmq.SUB)
        try:
            sub.setsockopt(zmq.LINGER, 0)
            sub.setsockopt(zmq.SUBSCRIBE, b"")
            sub.connect(pub.endpoint)
            message = None
            # PUB/SUB drops messages until the subscription is through: publish until one
            # arrives (bounded).
            for k in range(400):
                assert pub.publish(record(k))
                if sub.poll(50):
                    message = json.loads(sub.recv_string())
                    break
            assert message is not None, "no message reached the subscriber"
            assert set(POSE_COLUMNS) <= set(message)
            assert message["dropped"] == 0 and "sent_unix_s" in message
            assert pub.stats()["sent"] >= 1 and pub.stats()["dropped"] == 0
        finally:
            sub.close()
            ctx.term()


def test_zmq_publisher_without_pyzmq(monkeypatch):
    monkeypatch.setitem(sys.modules, "zmq", None)
    with pytest.raises(ImportError, match=r"pip install holopose\[stream\]"):
        ZmqPublisher()
