"""
# A hologram, its side band and the in-focus field

Simulate one off-axis hologram of the megarena target at a known pose on the reference
set-up, look at its spectrum (the zero order, the two side bands and the carrier), and
refocus it: `demodulate` takes the side band to the camera plane, `propagate` by +Z brings it
into focus (Z is the refocus distance, DESIGN.md section 2).
"""
import matplotlib.pyplot as plt
import numpy as np

import holopose as hp

setup = hp.SetUp.default()          # the reference 10x DHM, 12-bit 9 um megarena
pose = hp.Pose(x_um=55_000.0, y_um=61_000.0, z_um=60.0, alpha_rad=0.3)
holo = hp.simulate_hologram(setup, pose, seed=0)     # uint8 (1024, 1024), like a camera frame
print(holo.shape, holo.dtype, f"mean {holo.mean():.1f} DN")

# %%
# The spectrum: the carrier the set-up expects, and the one detected on the frame.
spectrum = np.fft.fftshift(np.abs(np.fft.fft2(holo - holo.mean())))
fx, fy = setup.carrier_cpp
found = hp.detect_carrier(holo, setup)
print(f"set-up carrier ({fx:+.4f}, {fy:+.4f}) cycles/px, detected "
      f"({found.fx:+.4f}, {found.fy:+.4f}) ({found.source}, margin {found.margin:.1f})")

# %%
# Refocus: at the camera plane the dots are blurred; at +Z they are sharp.
field = hp.demodulate(holo, setup)
focused = hp.propagate(field, pose.z_um, setup)
fig, ax = plt.subplots(1, 4, figsize=(14, 3.6))
ax[0].imshow(holo[:256, :256], cmap="gray")
ax[0].set_title("hologram (256 x 256 of it)")
ax[1].imshow(np.log1p(spectrum), cmap="magma", extent=(-0.5, 0.5, 0.5, -0.5))
ax[1].plot([fx], [fy], "c+", ms=14)
ax[1].set_title("spectrum, carrier +")
ax[1].set_xlabel("fx (cycles/px)")
ax[2].imshow(field.amplitude[:128, :128], cmap="gray")
ax[2].set_title("camera plane (Z = 0)")
ax[3].imshow(focused.amplitude[:128, :128], cmap="gray")
ax[3].set_title(f"refocused by +{pose.z_um:.0f} um")
for a in ax[[0, 2, 3]]:
    a.set_axis_off()
fig.tight_layout()
plt.show()
