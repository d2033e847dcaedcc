"""
# One frame's absolute pose

`measure_pose` takes a raw hologram to X, Y, Z and alpha: Z from the Talbot phases of the
lattice lobes, then the in-focus field at Z, then the pattern's code read in it (the absolute
position of the centre pixel, DESIGN.md section 2). Every result says how far to trust it:
the code bits read, the margin, and 1-sigma uncertainties from the fits.
"""
import matplotlib.pyplot as plt

import holopose as hp

setup = hp.SetUp.default()
truth = hp.Pose(x_um=40_000.0, y_um=52_000.0, z_um=-35.0, alpha_rad=1.1)
holo = hp.simulate_hologram(setup, truth, seed=2)

pose = hp.measure_pose(holo, setup)
print(f"decoded: {pose.decoded}, {pose.bits_read} code bits, margin {pose.margin:.1f} bits")
print(f"X error {1e3 * (pose.x_um - truth.x_um):+.2f} nm (sigma {1e3 * pose.sigma_um[0]:.2f} nm)")
print(f"Y error {1e3 * (pose.y_um - truth.y_um):+.2f} nm (sigma {1e3 * pose.sigma_um[1]:.2f} nm)")
print(f"Z error {pose.z_um - truth.z_um:+.4f} um (sigma {pose.sigma_z_um:.4f} um)")
print(f"alpha error {1e6 * (pose.alpha_rad - truth.alpha_rad):+.1f} urad")
print("stage times (ms):", {k: round(v, 1) for k, v in pose.times_ms.items()})

# %%
# What the decoder saw: the in-focus amplitude, and the thumbnail of per-site dot contrast in
# the pattern's own frame (the binary code is read from its coding lines).
field = hp.reconstruct(holo, setup, pose.z_um)
result = hp.decode_pattern(field, period_um=setup.pattern.period_um,
                           code_bits=setup.pattern.code_bits)
fig, ax = plt.subplots(1, 2, figsize=(10, 4.4))
ax[0].imshow(field.amplitude, cmap="gray")
ax[0].set_title(f"in focus at Z = {pose.z_um:.2f} um")
ax[1].imshow(result.details["thumbnail"], cmap="RdBu_r")
ax[1].set_title(f"site contrast, X = {result.x_um:.3f} um, Y = {result.y_um:.3f} um")
for a in ax:
    a.set_axis_off()
fig.tight_layout()
plt.show()
