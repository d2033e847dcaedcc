"""
# Tracking a stream, and reading the pose file back

A simulated live source renders the pattern along a 3-D Lissajous path (the demo's, paper
Fig. 5); the `Tracker` measures the first frame absolutely and then follows the pose from
the lattice lobes alone, around what its motion model predicts. `run_tracking` writes one
record a frame to a pose file, flushed as it goes. The file is then read back three ways.
"""
import csv
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import holopose as hp
from holopose.track import CsvSink, Tracker, open_source, read_poses, run_tracking

setup = hp.SetUp.default()
# The demo's path squeezed into 60 frames: up to 6.3 um (0.7 periods) a frame, changing
# direction as it goes. What the tracker gates on is the change of speed (the innovation:
# measured minus predicted), not the speed; a frame it doubts is measured absolutely and its
# record's `remeasure` says why. The `with` block ends the tracker's helper processes.
source = open_source("sim:lissajous?frames=60&seed=0")
out = Path(tempfile.mkdtemp()) / "poses.csv"
with CsvSink(out) as sink, Tracker(setup, reread_every=25) as tracker:
    summary = run_tracking(source, tracker, sinks=[sink], progress=False)
print({k: summary[k] for k in ("frames", "counts", "remeasures", "time_ms_median_all")})

# %%
# Read back with holopose (a dict of NumPy columns) and compare with the truth.
poses = read_poses(out)
truth = source.truth[:len(poses["frame"])]
err_x_nm = 1e3 * (poses["x_um"] - np.array([p.x_um for p in truth]))
err_z_um = poses["z_um"] - np.array([p.z_um for p in truth])
print(f"X error: RMS {np.sqrt(np.mean(err_x_nm ** 2)):.2f} nm; "
      f"Z error: RMS {np.sqrt(np.mean(err_z_um ** 2)):.3f} um")

# %%
# The same file with the standard library: the first two lines start with '#' (format and
# units), so skip them before the header.
with open(out, newline="") as f:
    rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
print(rows[0]["frame"], rows[0]["mode"], rows[-1]["x_um"])
# With pandas: pd.read_csv(out, comment="#"); with NumPy:
# np.genfromtxt(out, delimiter=",", names=True, comments="#", dtype=None, encoding=None)

# %%
fig = plt.figure(figsize=(10, 4))
ax = fig.add_subplot(1, 2, 1, projection="3d")
ax.plot(poses["x_um"] - poses["x_um"][0], poses["y_um"] - poses["y_um"][0], poses["z_um"],
        ".-")
ax.set_xlabel("X - X0 (um)")
ax.set_ylabel("Y - Y0 (um)")
ax.set_zlabel("Z (um)")
ax2 = fig.add_subplot(1, 2, 2)
ax2.plot(poses["frame"], err_x_nm, ".-", label="X error (nm)")
ax2.plot(poses["frame"], 1e3 * err_z_um / 10, ".-", label="Z error (nm / 10)")
ax2.set_xlabel("frame")
ax2.legend()
fig.tight_layout()
plt.show()
