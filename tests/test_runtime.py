"""Process settings for latency: the allocator tuning and its mechanism (page faults)."""
import json
import subprocess
import sys

import pytest

from holopose.runtime import minor_page_faults, tune_allocator

_CHILD = r"""
import json, sys, torch
from holopose.runtime import minor_page_faults, tune_allocator
torch.set_num_threads(1)
tuned = tune_allocator() if sys.argv[1] == "tuned" else {"applied": False}
import holopose as hp
model = hp.load_model("tinygedanken-1")
x = torch.randn(1, 1, 128, 128)
with torch.inference_mode():
    for _ in range(30):
        model(x)
    f0 = minor_page_faults()
    for _ in range(20):
        model(x)
print(json.dumps({"applied": tuned["applied"], "faults_per_call": (minor_page_faults() - f0) / 20}))
"""


def test_tune_allocator_checks_its_arguments():
    with pytest.raises(ValueError, match="mmap_threshold_mb"):
        tune_allocator(mmap_threshold_mb=64)
    with pytest.raises(ValueError, match="at least"):
        tune_allocator(mmap_threshold_mb=16, trim_threshold_mb=8)
    assert minor_page_faults() > 0


def test_tuned_allocator_touches_no_fresh_page_per_forward():
    """The mechanism behind the latency gain, counted rather than timed: once warm, a batch-1
    forward of the shipped model maps no fresh page (the default settings map hundreds)."""
    out = subprocess.run([sys.executable, "-c", _CHILD, "tuned"], check=True,
                         capture_output=True, text=True).stdout
    rec = json.loads(out.strip().splitlines()[-1])
    if not rec["applied"]:
        pytest.skip("the C library is not glibc: nothing to tune")
    # a forward allocates ~3.7 MB of temporaries (~930 pages); allow a little for one-offs
    assert rec["faults_per_call"] <= 5, rec
