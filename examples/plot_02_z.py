"""
# Z three ways: Talbot phases, classical autofocus, the learned model

The in-focus distance Z of one simulated frame, by the three estimators of
`holopose.estimate_z`:

- `talbot`: the Talbot phases of the pattern's lattice lobes, read in the raw hologram's
  spectrum (no refocusing, no network); the pose pipeline's default;
- `classical`: a sweep of refocused planes scored by binary coherence;
- the default learned model, `tinygedanken-1-v2` (trained on today's default set-up, alpha
  over the full circle), on a 7 x 7 grid of 128 x 128 crops.

The shipped `tinygedanken-1` learned holopose 0.1's set-up instead: on today's default it
warns and is far off (see the model cards).
"""
import warnings

import matplotlib.pyplot as plt

import holopose as hp

setup = hp.SetUp.default()
pose = hp.Pose(x_um=40_000.0, y_um=52_000.0, z_um=-35.0, alpha_rad=0.05)
holo = hp.simulate_hologram(setup, pose, seed=1)

talbot = hp.estimate_z(holo, setup, method="talbot")
# estimate_z(holo, setup, method="classical") wraps autofocus; called directly, it also
# returns the coarse sweep, plotted below.
result = hp.autofocus(holo, setup, z_range_um=(-80.0, 80.0))
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    learned = hp.estimate_z(holo, setup)            # the default model, tinygedanken-1-v2
for w in caught:
    print("warning:", str(w.message).splitlines()[0])
rows = [("talbot", float(talbot), talbot.time_ms),
        ("classical", result.z_um, result.time_ms),
        (learned.method, float(learned), learned.time_ms)]
for name, z, ms in rows:
    print(f"{name:>15}: Z = {z:8.3f} um (error {z - pose.z_um:+.3f} um, {ms:.0f} ms)")

# %%
# The classical search's coarse sweep: the binary-coherence score against the refocus
# distance, with each estimate marked.
fig, ax = plt.subplots(figsize=(8, 3.5))
ax.plot(result.sweep_z_um, result.sweep_scores, ".-", color="0.3", label="binary coherence")
for (name, z, _), colour in zip(rows, ("C0", "C1", "C3")):
    if abs(z) < 80:
        ax.axvline(z, color=colour, ls="--", label=f"{name}: {z:.2f} um")
ax.axvline(pose.z_um, color="k", lw=0.8, label=f"label: {pose.z_um:.2f} um")
ax.set_xlabel("refocus distance Z (um)")
ax.set_ylabel("score")
ax.legend(fontsize=8)
fig.tight_layout()
plt.show()
