"""Real-time scheduling of the live path (issue 24, latency): the priority's checks, a
refusal that warns, and the threads and the survey's child at SCHED_FIFO where the machine
allows it."""
from __future__ import annotations

import os

import pytest

import holopose as hp
from holopose.track import PoseServer, Tracker
from holopose.track.priority import check_priority, fifo_refusal, realtime, set_fifo

from conftest import in_a_thread

SMALL = hp.SetUp.default().replace(shape=(768, 768))


def test_the_priority_is_checked_everywhere_it_is_taken():
    assert check_priority(None) is None and check_priority(10) == 10
    for bad in (0, 50, -3):
        with pytest.raises(ValueError, match="1..49"):
            check_priority(bad)
    for bad in (True, 1.5, "10"):
        with pytest.raises(TypeError, match="whole number"):
            check_priority(bad)
    with pytest.raises(ValueError, match="realtime_priority"):
        Tracker(SMALL, realtime_priority=99)
    with pytest.raises(ValueError, match="realtime_priority"):
        PoseServer(realtime_priority=0)


def test_a_refused_priority_warns_and_leaves_the_policy(monkeypatch):
    calls = []

    def refuse(pid, policy, param):
        calls.append((pid, policy))
        raise PermissionError(1, "Operation not permitted")
    monkeypatch.setattr(os, "sched_setscheduler", refuse, raising=False)
    monkeypatch.setattr(os, "SCHED_FIFO", 1, raising=False)
    monkeypatch.setattr(os, "sched_param", lambda p: p, raising=False)
    assert "ulimit -r" in set_fifo(5)
    with pytest.warns(RuntimeWarning, match="real-time priority 7 not set: no right"):
        with realtime(7) as got:
            assert got is False
    # Refused: nothing to restore afterwards (one call for set_fifo, one for the block).
    assert len(calls) == 2
    with realtime(None) as got:
        assert got is False
    assert len(calls) == 2


def test_realtime_puts_the_calling_thread_at_fifo_and_restores_it():
    why = fifo_refusal()
    if why:
        pytest.skip(f"this machine refuses SCHED_FIFO: {why}")

    def body():
        before = os.sched_getscheduler(0)
        with realtime(3) as got:
            inside = (got, os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
        return before, inside, os.sched_getscheduler(0)
    before, inside, after = in_a_thread(body)
    assert inside == (True, os.SCHED_FIFO, 3)
    assert after == before != os.SCHED_FIFO


def test_the_survey_child_and_the_stream_sender_run_at_the_priority():
    why = fifo_refusal()
    if why:
        pytest.skip(f"this machine refuses SCHED_FIFO: {why}")
    import socket

    from holopose.track.survey_worker import SurveyWorker
    with SurveyWorker(SMALL, SMALL.shape, realtime_priority=4) as worker:
        assert worker.realtime_refused == ""
        pid = worker._proc.pid
        assert os.sched_getscheduler(pid) == os.SCHED_FIFO
        assert os.sched_getparam(pid).sched_priority == 4
        assert worker.wait_ready()        # it starts and works at that policy
    with PoseServer(realtime_priority=4) as server:
        with socket.create_connection(server.address, timeout=10) as sock:
            assert server.wait_for_clients(1, timeout_s=10.0)
            sock.makefile().readline()     # the header: the sender thread has started
            stats = server.stats()
    assert stats[0]["realtime_refused"] == ""


def test_the_refusal_probe_leaves_the_caller_alone():
    if not hasattr(os, "sched_getscheduler"):
        pytest.skip("no scheduling policies on this platform")
    before = os.sched_getscheduler(0)
    why = fifo_refusal()
    assert isinstance(why, str) and os.sched_getscheduler(0) == before
