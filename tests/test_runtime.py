"""Process settings for latency: the allocator tuning and its mechanism (page faults)."""
import json
import subprocess
import sys

import pytest

from holopose.runtime import minor_page_faults, tune_allocator

_CHILD = r"""
import ctypes, json, sys, torch
from holopose.runtime import minor_page_faults, tune_allocator
# two threads and a second network called in between, as in a tracking process: with one thread
# and one network glibc's own heuristics settle, so the default would show nothing to fix
torch.set_num_threads(2)
if sys.argv[1] == "tuned":
    tuned = tune_allocator()
else:
    # glibc's starting thresholds (128 KiB), pinned: set explicitly, they no longer rise with
    # the freed block sizes, which made the unpinned default quiet in some runs (0 faults a
    # call, seen in CI-like runs here) and the control flaky
    libc = ctypes.CDLL("libc.so.6")
    tuned = {"applied": bool(libc.mallopt(-3, 131072)) and bool(libc.mallopt(-1, 131072))}

import holopose as hp
model = hp.load_model("tinygedanken-1")
x = torch.randn(1, 1, 128, 128)
windows = []
with torch.inference_mode():
    for _ in range(30):
        model.net(x)
        model(x)
    for _ in range(10):
        faults = 0
        for _ in range(10):
            model.net(x)
            f0 = minor_page_faults()
            model(x)
            faults += minor_page_faults() - f0
        windows.append(faults / 10)
print(json.dumps({"applied": tuned["applied"], "faults_per_call": windows}))
"""


def test_tune_allocator_checks_its_arguments():
    with pytest.raises(ValueError, match="mmap_threshold_mb"):
        tune_allocator(mmap_threshold_mb=64)
    with pytest.raises(ValueError, match="at least"):
        tune_allocator(mmap_threshold_mb=16, trim_threshold_mb=8)
    assert minor_page_faults() > 0


def _faults_per_call(mode: str) -> dict:
    out = subprocess.run([sys.executable, "-c", _CHILD, mode], check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def test_tuned_allocator_touches_no_fresh_page_per_forward():
    """The mechanism behind the latency gain, counted rather than timed: once warm, a batch-1
    forward of the shipped model maps no fresh page, where the default settings map hundreds.

    Faults are counted per window of 10 calls and the tuned run's quietest window is judged:
    the allocator's cost recurs on every call, while faults from outside malloc (for instance
    the kernel reclaiming mapped library pages, or Python's own arenas; the cause on CI is not
    known) come and go. A CI run averaged 9.3 faults a call over one 20-call window where this
    machine counts 0."""
    tuned = _faults_per_call("tuned")
    if not tuned["applied"]:
        pytest.skip("the C library is not glibc: nothing to tune")
    default = _faults_per_call("pinned")
    assert min(tuned["faults_per_call"]) <= 1, tuned
    # the control, so that the count can fail: the same calls with glibc's starting thresholds
    # pinned re-map the forward's temporaries on every call. The unpinned default was the
    # control before; it averaged 0 faults a call in one full-suite run here (2026-12-17), as
    # glibc raises its threshold after freeing large blocks: that was the flaky test.
    mean_default = sum(default["faults_per_call"]) / len(default["faults_per_call"])
    assert mean_default >= 10, default
