"""Headless set-up for the napari plugin's tests.

Qt runs on its ``offscreen`` platform. napari's canvas needs OpenGL, which that platform takes
from an X server's GLX: without a ``DISPLAY``, a private Xvfb is started for the session (the
Debian package ``xvfb``; ``.ci/run`` installs it). ``--screenshots DIR`` writes the widgets'
screenshots there (``make test-gui SCREENSHOTS=docs/images/napari`` for the docs).
"""
from __future__ import annotations

import os
import shutil
import subprocess

import numpy as np
import pytest

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

_XVFB: subprocess.Popen | None = None


def pytest_addoption(parser):
    parser.addoption("--screenshots", default=None, metavar="DIR",
                     help="write the widgets' screenshots (PNG) into DIR")


def pytest_configure(config):
    global _XVFB
    if os.environ.get("DISPLAY") or os.environ["QT_QPA_PLATFORM"] not in ("offscreen", "xcb"):
        return
    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        raise pytest.UsageError(
            "napari's canvas needs OpenGL, which Qt's offscreen platform gets from an X server: "
            "set DISPLAY, or install Xvfb (apt-get install xvfb; .ci/run does it)")
    read, write = os.pipe()
    # Xvfb lives as long as this process: a shell holds it and kills it when our end of its
    # stdin closes, i.e. after Qt has let go of the display at exit (killing it earlier makes
    # Qt abort on a lost X connection).
    _XVFB = subprocess.Popen(
        ["sh", "-c", 'Xvfb "$@" & x=$!; read _; kill $x', "sh", "-displayfd", str(write),
         "-screen", "0", "1600x1200x24", "-nolisten", "tcp"],
        stdin=subprocess.PIPE, pass_fds=(write,), stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL)
    os.close(write)
    with os.fdopen(read) as fh:
        number = fh.readline().strip()
    if not number:
        raise pytest.UsageError(f"Xvfb ({xvfb}) did not start: no display number")
    os.environ["DISPLAY"] = f":{number}"


@pytest.fixture(scope="session")
def torch_one_thread():
    import torch
    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def setup_512(torch_one_thread):
    import holopose as hp
    return hp.SetUp.default().replace(shape=(512, 512))


@pytest.fixture(scope="session")
def setup_768(torch_one_thread):
    import holopose as hp
    return hp.SetUp.default().replace(shape=(768, 768))


#: The poses the frames are simulated at.
TRUTH_512 = dict(x_um=55_000.0, y_um=61_000.0, z_um=40.0, alpha_rad=0.07)
TRUTH_768 = dict(x_um=54_321.0, y_um=60_123.0, z_um=-25.0, alpha_rad=0.3)


@pytest.fixture(scope="session")
def frame_512(setup_512):
    """A 512 x 512 hologram at TRUTH_512 (Z methods, refocus)."""
    import holopose as hp
    return hp.simulate_hologram(setup_512, hp.Pose(**TRUTH_512), seed=3)


@pytest.fixture(scope="session")
def frame_768(setup_768):
    """A 768 x 768 hologram at TRUTH_768: large enough (52 periods) to decode a 12-bit code."""
    import holopose as hp
    return hp.simulate_hologram(setup_768, hp.Pose(**TRUTH_768), seed=4)


@pytest.fixture
def screenshot_dir(request, tmp_path):
    path = request.config.getoption("--screenshots")
    out = tmp_path if path is None else os.path.abspath(path)
    os.makedirs(out, exist_ok=True)
    return out


def save_screenshot(viewer, directory, name: str) -> str:
    """The whole window (canvas and docks) as ``directory/name``; checks it is not blank."""
    from qtpy.QtWidgets import QApplication
    window = viewer.window._qt_window
    window.resize(1500, 950)
    QApplication.processEvents()
    path = os.path.join(directory, name)
    image = viewer.screenshot(path, canvas_only=False, flash=False)
    assert image.ndim == 3 and np.asarray(image)[..., :3].std() > 5, f"{name} looks blank"
    return path
