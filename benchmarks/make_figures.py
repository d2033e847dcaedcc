"""Figures of the docs (docs/figures/*.png), from the simulator with the default set-up.

    .venv/bin/python benchmarks/make_figures.py
"""
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

import holopose as hp  # noqa: E402
from holopose.demo import field_correlation  # noqa: E402
from holopose.simulate import illumination_envelope, infocus_field  # noqa: E402

OUT = Path(__file__).resolve().parents[1] / "docs" / "figures"


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    setup = hp.SetUp.default()
    pose = hp.Pose(x_um=55_000.0, y_um=61_000.0, z_um=60.0, alpha_rad=0.07, beta_rad=0.0025,
                   gamma_rad=-0.0015)
    holo = hp.simulate_hologram(setup, pose, seed=0)
    field = hp.demodulate(holo, setup)
    focused = hp.propagate(field, pose.z_um, setup)
    spec = np.log10(np.abs(np.fft.fftshift(np.fft.fft2(holo - holo.mean()))) + 1)
    fig, ax = plt.subplots(1, 5, figsize=(17, 3.8))
    ax[0].imshow(holo[400:528, 400:528], cmap="gray")
    ax[0].set_title(f"hologram (128 px crop)\nmean {holo.mean():.0f} DN, std {holo.std():.0f}")
    ax[1].imshow(spec, cmap="magma", extent=(-0.5, 0.5, 0.5, -0.5))
    fx, fy = setup.carrier_cpp
    ax[1].set_title(f"log |spectrum| (cycles/px)\nside bands at +-({fx:.3f}, {fy:.3f})")
    ax[2].imshow(field.amplitude[300:556, 300:556], cmap="gray")
    ax[2].set_title(f"camera plane |u| (Z = {pose.z_um:.0f} um)")
    ax[3].imshow(focused.amplitude[300:556, 300:556], cmap="gray")
    ax[3].set_title("refocused by +Z: |u| (rings)")
    ax[4].imshow(hp.optics.remove_tilt(focused.values)[0].angle()[300:556, 300:556],
                 cmap="twilight")
    ax[4].set_title("refocused phase (tilt removed)")
    for a in ax[[0, 2, 3, 4]]:
        a.axis("off")
    fig.tight_layout()
    fig.savefig(OUT / "simulated_hologram.png", dpi=70)
    plt.close(fig)

    truth = (infocus_field(setup, pose) * illumination_envelope(setup))[256:768, 256:768].abs()
    offsets = np.linspace(-20, 20, 41)
    stack = hp.propagate(field, torch.tensor(pose.z_um + offsets), setup).values
    corr = [field_correlation(stack[k, 256:768, 256:768].abs(), truth)
            for k in range(len(offsets))]
    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    ax.plot(offsets, corr, "o-", ms=3)
    ax.axvline(0, color="k", lw=0.5)
    ax.axhline(0.99, color="r", lw=0.5, ls="--")
    ax.set_xlabel("refocus distance - label Z (um)")
    ax.set_ylabel("amplitude correlation with truth")
    ax.set_title("refocusing a noisy simulated hologram by its label")
    fig.tight_layout()
    fig.savefig(OUT / "refocus_identity.png", dpi=80)
    plt.close(fig)
    print(f"wrote {OUT}/simulated_hologram.png, refocus_identity.png; "
          f"peak correlation {max(corr):.4f} at offset {offsets[int(np.argmax(corr))]:+.1f} um")


if __name__ == "__main__":
    main()
