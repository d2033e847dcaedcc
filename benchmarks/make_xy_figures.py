"""Figure of the XY decoder at work: docs/figures/xy_decode.png.

    python benchmarks/make_xy_figures.py [--stress runs/xy-stress.csv]

Panels: a 768 x 768 in-focus view (intensity, dark dots) with the decoded centre site; the
per-site contrast thumbnail with the coding lines found; the soft bits read along each axis
against the code at the decoded position; and, given a stress-test CSV, the error histograms.
"""
from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--stress", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=Path("docs/figures/xy_decode.png"))
    args = ap.parse_args()
    from holopose.optics.setup import SetUp
    from holopose.pattern import Pose, decode_pattern
    from holopose.pattern.code import code_stream
    from holopose.simulate.views import render_view
    setup = SetUp.default()
    p, n = setup.pattern.period_um, setup.pattern.code_bits
    pose = Pose(x_um=55_000.0, y_um=61_000.0, alpha_rad=0.35)
    view = render_view(setup, pose, 768, rng=np.random.default_rng(0))
    res = decode_pattern(view.data, period_um=p, code_bits=n)
    d = res.details
    panels = 4 if args.stress else 3
    fig, ax = plt.subplots(1, panels, figsize=(4.2 * panels, 4.2))
    ax[0].imshow(view.data, cmap="gray")
    ax[0].plot(384, 384, "r+", ms=14)
    ax[0].set_title(f"view 768 px, alpha {pose.alpha_rad:.2f} rad\n"
                    f"X err {(res.x_um - view.truth.x_um) * 1e3:+.1f} nm, "
                    f"Y err {(res.y_um - view.truth.y_um) * 1e3:+.1f} nm", fontsize=9)
    ax[0].axis("off")
    t = d["thumbnail"]
    ax[1].imshow(t, cmap="magma")
    ax[1].set_title(f"per-site contrast ({t.shape[1]} x {t.shape[0]} sites)\n"
                    f"polarity {d['polarity']:+d}, cell fit {d['cell_score']:.2f}", fontsize=9)
    ax[1].set_xlabel("site m (lobe 1)")
    ax[1].set_ylabel("site n (lobe 2)")
    code = code_stream(n).astype(int) * 2 - 1
    for k, (a, name) in enumerate(zip(d["axes"], ("axis 1", "axis 2"))):
        b = np.array(a["bits"])
        q = a["q0"] + a["direction"] * np.arange(len(b))
        ok = (q >= 0) & (q < len(code))
        colour = ("tab:blue", "tab:orange")[k]
        x = np.arange(len(b)) + 0.2 * k - 0.1
        ax[2].bar(x, b, width=0.4, color=colour, label=f"{name}: bits read")
        ax[2].plot(x[ok], code[q[ok]] * 1.12, "_", color=colour, ms=7, mew=2,
                   label=f"{name}: code at the decoded position")
    ax[2].set_ylim(-1.3, 1.3)
    ax[2].set_title(f"soft bits and the code at the decoded position\n"
                    f"{res.bits_read} bits, margin {res.margin:.1f} bits", fontsize=9)
    ax[2].set_xlabel("coding line")
    ax[2].legend(fontsize=7, loc="lower right")
    if args.stress:
        rows = list(csv.DictReader(line for line in args.stress.open()
                                   if not line.startswith("#")))
        ok = [r for r in rows if r["decoded"] == "1" and r["correct"] == "1"
              and r["kind"] in ("clean", "field")]
        ex = np.array([float(r["err_x_nm"]) for r in ok] + [float(r["err_y_nm"]) for r in ok])
        ax[3].hist(ex, bins=60, color="tab:blue")
        ax[3].set_xlabel("X and Y error (nm)")
        ax[3].set_title(f"{len(ok)} clean/field views of the stress test\n"
                        f"RMS {math.sqrt(float((ex ** 2).mean())):.2f} nm, max "
                        f"{float(np.abs(ex).max()):.2f} nm", fontsize=9)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=90)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
