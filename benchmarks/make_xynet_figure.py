"""Figure of the learned XY reader at work: docs/figures/xynet-1.png.

    python benchmarks/make_xynet_figure.py [--log runs/xy1/log.csv]

Panels (the seed paper's Fig. 5(a, b), and what lies between): a raw 768 x 768 simulated
hologram at Z = 45 um; the dot map the model predicts from it; the true in-focus dot map; the
64 x 64 site-frame binary thumbnail with its wrong cells marked; and, given the training log,
the training and validation losses.
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="xynet-1")
    ap.add_argument("--log", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=Path("docs/figures/xynet-1.png"))
    args = ap.parse_args()
    from holopose.models.xynet import STRIDE, dot_map_target, load_xy_model
    from holopose.optics.setup import SetUp
    from holopose.pattern import Pose
    from holopose.pattern.code import dot_present
    from holopose.simulate.hologram import simulate_hologram
    from holopose.simulate.views import truth_for_window

    setup = SetUp.default()
    model = load_xy_model(args.model)
    pose = Pose(x_um=48_000.0, y_um=71_000.0, z_um=45.0, alpha_rad=0.5, beta_rad=0.001,
                gamma_rad=-0.002)
    window = (128, 128, 768, 768)
    holo = simulate_hologram(setup, pose, seed=3)[128:896, 128:896]
    truth = truth_for_window(setup, pose, window)
    res = model.decode(holo)
    label = dot_map_target(setup, truth, (768, 768))
    panels = 5 if args.log else 4
    fig, ax = plt.subplots(1, panels, figsize=(4 * panels, 4.4))
    ax[0].imshow(holo[:192, :192], cmap="gray")
    ax[0].set_title(f"raw hologram (192 px corner of 768)\nZ = {pose.z_um:g} um, alpha = "
                    f"{pose.alpha_rad:g} rad", fontsize=9)
    ax[1].imshow(res.details["dot_map"], cmap="magma", vmin=0, vmax=1)
    ax[1].set_title(f"predicted dot map ({STRIDE} px cells)\n"
                    f"{res.details['map_time_s'] * 1e3:.0f} ms", fontsize=9)
    ax[2].imshow(label, cmap="magma", vmin=0, vmax=1)
    ax[2].set_title("true in-focus dot map", fontsize=9)
    if res.decoded:
        thumb = res.details["thumbnail"]
        i0, j0 = res.details["thumbnail_origin"]
        jj, ii = np.meshgrid(np.arange(j0, j0 + 64), np.arange(i0, i0 + 64), indexing="ij")
        true_bits = dot_present(ii, jj, setup.pattern.code_bits).astype(bool)
        seen = ~np.isnan(thumb)
        wrong = seen & ((thumb > 0.5) != true_bits)
        shown = np.where(seen, (thumb > 0.5).astype(float), 0.5)
        ax[3].imshow(shown, cmap="gray", vmin=0, vmax=1)
        wy, wx = np.nonzero(wrong)
        ax[3].plot(wx, wy, "r.", ms=4)
        err = ((res.x_um - truth.x_um) * 1e3, (res.y_um - truth.y_um) * 1e3)
        ax[3].set_title(f"64 x 64 site thumbnail: {wrong.sum()} of {seen.sum()} cells wrong (red)"
                        f"\nX err {err[0]:+.0f} nm, Y err {err[1]:+.0f} nm", fontsize=9)
    else:
        ax[3].set_title(f"not decoded: {res.reason}", fontsize=8)
    for a in ax[:4]:
        a.set_xticks([])
        a.set_yticks([])
    if args.log:
        rows = list(csv.DictReader(args.log.open()))
        step = [int(r["step"]) for r in rows]
        ax[4].plot(step, [float(r["train_bce"]) for r in rows], label="train")
        ax[4].plot(step, [float(r["val_bce"]) for r in rows], label="validation")
        ax[4].set_ylim(0.1, 0.3)
        ax[4].set_xlabel("step (batch of 8 crops, 384 px)")
        ax[4].set_ylabel("binary cross-entropy")
        ax[4].set_title("training of the model", fontsize=9)
        ax[4].legend(fontsize=8)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name("." + args.out.name)
    fig.savefig(tmp, dpi=80, format="png")
    tmp.replace(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
