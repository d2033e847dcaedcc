"""The report's PNG figures: trajectory, axes, errors, timing and the first hologram."""
from __future__ import annotations

import math
import textwrap
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from holopose.io.writers import atomic_path
from holopose.report.stats import _AXES, _LABELS, _errors, _wrap
from holopose.report.tables import Table
from holopose.report.text import _fmt
from holopose.track.records import MODES


_DPI = 110
_OUTLIER_COLOUR = "tab:red"


def _new_figure(figsize: tuple[float, float]) -> Any:
    # A bare Figure with its own Agg canvas: no pyplot, so no global backend switch and no
    # figure manager keeping figures alive in a long-running process.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Any, path: Path) -> Path:
    with warnings.catch_warnings():
        # tight_layout warns on 3-D axes and colour bars; the result is still fine.
        warnings.simplefilter("ignore", UserWarning)
        fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=_DPI)
    return path


def _origin(poses: Table, truth: Table | None) -> dict[str, float]:
    """The reference (first decoded pose, else the first truth row) for relative plots."""
    ok = (poses["decoded"] != 0) & np.isfinite(poses["x_um"]) & np.isfinite(poses["y_um"])
    if ok.any():
        i = int(np.argmax(ok))
        src = poses
    elif truth is not None:
        i, src = 0, truth
    else:
        return {"x_um": 0.0, "y_um": 0.0, "alpha_rad": 0.0}
    alpha = src["alpha_rad"][i]
    return {"x_um": float(src["x_um"][i]), "y_um": float(src["y_um"][i]),
            "alpha_rad": float(alpha) if np.isfinite(alpha) else 0.0}


def _plot_values(table: Table, origin: dict[str, float]) -> dict[str, np.ndarray]:
    """x, y as um from the origin, z in um, alpha as mrad from the origin (float64)."""
    return {"x": table["x_um"] - origin["x_um"], "y": table["y_um"] - origin["y_um"],
            "z": table["z_um"].astype(np.float64),
            "alpha": _wrap(table["alpha_rad"] - origin["alpha_rad"]) * 1e3}


_PLOT_LABELS = {"x": "X - X0 (um)", "y": "Y - Y0 (um)", "z": "Z (um)",
                "alpha": "alpha - alpha0 (mrad)"}


def _trajectory_figure(poses: Table, truth: Table | None, stats: Mapping[str, Any],
                       title: str, path: Path) -> Path:
    origin = _origin(poses, truth)
    fig = _new_figure((7.0, 6.0))
    ax = fig.add_subplot(projection="3d")
    v = _plot_values(poses, origin)
    ok = (poses["decoded"] != 0) & np.isfinite(v["x"]) & np.isfinite(v["y"]) \
        & np.isfinite(v["z"])
    if truth is not None:
        tv = _plot_values(truth, origin)
        ax.plot(tv["x"], tv["y"], tv["z"], color="k", lw=0.7, alpha=0.7, label="truth")
    if ok.any():
        ax.plot(v["x"][ok], v["y"][ok], v["z"][ok], color="tab:blue", lw=0.5, alpha=0.5)
        size = 9 if ok.sum() <= 500 else 2
        sc = ax.scatter(v["x"][ok], v["y"][ok], v["z"][ok], c=poses["frame"][ok], s=size,
                        cmap="viridis", depthshade=False, label="measured")
        cb = fig.colorbar(sc, ax=ax, shrink=0.6, pad=0.12)
        cb.set_label("frame")
        bad = ok & np.isin(poses["frame"], stats["outlier_frames"])
        if bad.any():
            ax.scatter(v["x"][bad], v["y"][bad], v["z"][bad], color=_OUTLIER_COLOUR, s=30,
                       depthshade=False, label=f"outliers ({int(bad.sum())})")
        ax.legend(fontsize=8, loc="upper left")
    else:
        ax.text2D(0.5, 0.5, "no decoded pose", transform=ax.transAxes, ha="center",
                  color=_OUTLIER_COLOUR)
    ax.set_xlabel("X - X0 (um)", fontsize=9)
    ax.set_ylabel("Y - Y0 (um)", fontsize=9)
    ax.set_zlabel("Z (um)", fontsize=9)
    ax.tick_params(labelsize=7)
    ax.set_title(f"{title}: measured path, {int(ok.sum())} decoded poses\n"
                 f"X0 = {origin['x_um']:.3f} um, Y0 = {origin['y_um']:.3f} um "
                 f"(first decoded pose)", fontsize=9)
    return _save(fig, path)


def _axes_figure(poses: Table, truth: Table | None, stats: Mapping[str, Any], title: str,
                 path: Path) -> Path:
    from matplotlib.ticker import MaxNLocator
    origin = _origin(poses, truth)
    v = _plot_values(poses, origin)
    tv = _plot_values(truth, origin) if truth is not None else None
    decoded = poses["decoded"] != 0
    frames = poses["frame"]
    undecoded = frames[~decoded]
    # The out-of-plane tilt, when the file has it (holopose-poses-2): one more panel.
    beta = poses.get("beta_rad", np.full(len(frames), np.nan))
    gamma = poses.get("gamma_rad", np.full(len(frames), np.nan))
    has_tilt = bool((decoded & np.isfinite(beta) & np.isfinite(gamma)).any())
    fig = _new_figure((8.5, 10.5 if has_tilt else 8.5))
    axs = fig.subplots(5 if has_tilt else 4, 1, sharex=True)
    if has_tilt:
        ax = axs[4]
        for values, name, colour in ((beta, "beta", "tab:blue"), (gamma, "gamma", "tab:orange")):
            ok = decoded & np.isfinite(values)
            ax.plot(frames[ok], values[ok] * 1e3, ".", color=colour, ms=3.5, label=name)
        ax.set_ylabel("tilt (mrad)", fontsize=9)
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best", frameon=False)
    for ax, axis in zip(axs, ("x", "y", "z", "alpha")):
        if tv is not None:
            # Above the points: a long run's points would hide it otherwise.
            ax.plot(truth["frame"], tv[axis], color="k", lw=0.8, alpha=0.8, zorder=3,
                    label="truth")
        ok = decoded & np.isfinite(v[axis])
        ax.plot(frames[ok], v[axis][ok], ".", color="tab:blue", ms=3.5, label="measured")
        bad = ok & np.isin(frames, stats["axes"][axis]["outlier_frames"])
        if bad.any():
            ax.plot(frames[bad], v[axis][bad], "o", color=_OUTLIER_COLOUR, ms=5, zorder=4,
                    label="outlier" if stats["kind"] == "truth" else "jump")
        if undecoded.size:
            # Along the bottom edge, in axes coordinates: visible whatever the data range.
            ax.plot(undecoded, np.full(undecoded.size, 0.03), "|", color="0.35", ms=9,
                    mew=1.5, transform=ax.get_xaxis_transform(), clip_on=False,
                    label=f"undecoded ({undecoded.size})")
        ax.set_ylabel(_PLOT_LABELS[axis], fontsize=9)
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=7, loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=4,
                  frameon=False)
    axs[-1].set_xlabel("frame")
    axs[-1].xaxis.set_major_locator(MaxNLocator(integer=True))
    fig.suptitle(f"{title}: pose against frame\nX0 = {origin['x_um']:.3f} um, "
                 f"Y0 = {origin['y_um']:.3f} um, alpha0 = {origin['alpha_rad']:.6f} rad "
                 f"(first decoded pose)", fontsize=9)
    return _save(fig, path)


def _errors_figure(poses: Table, truth: Table, stats: Mapping[str, Any], title: str,
                   path: Path) -> Path:
    _, _, errors, _ = _errors(poses, truth)
    fig = _new_figure((9.0, 6.5))
    axs = fig.subplots(2, 2).ravel()
    for ax, (axis, err) in zip(axs, errors.items()):
        a = stats["axes"][axis]
        e = err[np.isfinite(err)]
        thr = a["threshold"]
        unit = a["unit"]
        if e.size:
            lim = max(float(np.max(np.abs(e))) * 1.05, 1.2 * thr)
            bins = int(np.clip(e.size // 2, 40, 80))
            ax.hist(e, bins=bins, range=(-lim, lim), color="tab:blue")
            inside = np.abs(e) <= thr
            if (~inside).any():  # the outliers in red on top of the same bins
                ax.hist(e[~inside], bins=bins, range=(-lim, lim), color=_OUTLIER_COLOUR)
            ax.set_xlim(-lim, lim)
        else:
            ax.text(0.5, 0.5, "no decoded frame", transform=ax.transAxes, ha="center")
        for s in (-thr, thr):
            ax.axvline(s, color=_OUTLIER_COLOUR, ls="--", lw=1)
        d = _AXES[axis][2]
        ax.set_title(f"{_LABELS[axis]}: RMS {_fmt(a['rms'], d)} {unit}, median "
                     f"{_fmt(a['median'], d)} {unit}\n{a['n_outliers']} of {a['n']} beyond "
                     f"+-{thr:g} {unit}", fontsize=9)
        ax.set_xlabel(f"{_LABELS[axis]} error, measured - truth ({unit})", fontsize=9)
        ax.set_ylabel("frames", fontsize=9)
        ax.tick_params(labelsize=8)
    fig.suptitle(f"{title}: errors against the truth ({stats['n_decoded']} of "
                 f"{stats['n_frames']} frames decoded)", fontsize=10)
    return _save(fig, path)


def _timing_figure(poses: Table, title: str, path: Path) -> Path:
    from matplotlib.ticker import MaxNLocator
    t = poses["time_ms"]
    fig = _new_figure((9.5, 3.8))
    ax1, ax2 = fig.subplots(1, 2, gridspec_kw={"width_ratios": (2, 1)})
    modes = [m for m in MODES if m in set(poses["mode"])]
    modes += sorted(set(poses["mode"]) - set(modes))
    ok_all = np.isfinite(t)
    hi = float(np.max(t[ok_all]))
    lo = float(np.min(t[ok_all]))
    span = (lo, hi) if hi > lo else (lo - 0.5, hi + 0.5)
    for m in modes:
        sel = (poses["mode"] == m) & ok_all
        if not sel.any():
            continue
        label = f"{m or '?'} ({int(sel.sum())})"
        ax1.plot(poses["frame"][sel], t[sel], ".", ms=3.5, label=label)
        ax2.hist(t[sel], bins=30, range=span, alpha=0.6, label=label)
    med = float(np.median(t[ok_all]))
    ax1.axhline(med, color="k", lw=0.7, ls=":")
    ax1.set_xlabel("frame")
    ax1.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax1.set_ylabel("time per frame (ms)")
    ax1.set_title(f"{title}: time per frame by mode\nmedian {med:.1f} ms "
                  f"({1e3 / med:.0f} frames/s)" if med > 0 else f"{title}: time per frame",
                  fontsize=9)
    ax1.legend(fontsize=7)
    ax1.grid(alpha=0.3)
    ax2.set_xlabel("time per frame (ms)")
    ax2.set_ylabel("frames")
    ax2.set_title("distribution", fontsize=9)
    return _save(fig, path)


def _hologram_figure(hologram: np.ndarray, setup: Any, record: dict[str, Any], z_um: float,
                     z_source: str, title: str, path: Path) -> tuple[Path, dict[str, Any]]:
    """Raw hologram, reconstruction at Z, and the decoder's reading of it."""
    from holopose.optics import reconstruct
    from holopose.pattern.decode import decode_pattern
    h, w = hologram.shape
    px = setup.pixel_um
    extent = (0.0, w * px, h * px, 0.0)
    info: dict[str, Any] = {"frame": record["frame"], "z_um": z_um, "z_source": z_source}
    field = result = None
    try:
        field = reconstruct(hologram, setup, z_um, carrier_cpp=setup.carrier_cpp)
        result = decode_pattern(field, period_um=setup.pattern.period_um,
                                code_bits=setup.pattern.code_bits, pixel_um=setup.pixel_um)
    except (ValueError, RuntimeError) as exc:  # a blank or odd frame still gets its panel
        info.update(decoded=False, reason=f"{type(exc).__name__}: {exc}")
    if result is not None:
        info.update(decoded=bool(result.decoded), reason=result.reason, x_um=result.x_um,
                    y_um=result.y_um, alpha_rad=result.alpha_rad, bits_read=result.bits_read,
                    margin=result.margin, pixel_um=result.pixel_um,
                    period_px=result.period_px)
    details = result.details if result is not None else {}

    fig = _new_figure((12.5, 8.0))
    axs = fig.subplots(2, 3)
    ax = axs[0, 0]
    im = ax.imshow(hologram, cmap="gray", extent=extent)
    fig.colorbar(im, ax=ax, shrink=0.8, label="DN")
    ax.set_title(f"raw hologram ({h} x {w} px)\nmean {hologram.mean():.0f}, std "
                 f"{hologram.std():.0f} DN; inset: centre 48 px", fontsize=9)
    # Downsampled to a panel, the 2.66 px fringes alias into moire; a small inset shows them.
    inset = ax.inset_axes((0.62, 0.62, 0.36, 0.36))
    c0, r0 = max(0, w // 2 - 24), max(0, h // 2 - 24)
    inset.imshow(hologram[r0:r0 + 48, c0:c0 + 48], cmap="gray", interpolation="nearest")
    inset.set_xticks([])
    inset.set_yticks([])
    if field is not None:
        amp = field.amplitude.detach().cpu().numpy()
        phase = field.phase.detach().cpu().numpy()
        im = axs[0, 1].imshow(amp, cmap="gray", extent=extent)
        fig.colorbar(im, ax=axs[0, 1], shrink=0.8, label="|u| (side-band DN)")
        im = axs[0, 2].imshow(phase, cmap="twilight", vmin=-np.pi, vmax=np.pi, extent=extent)
        fig.colorbar(im, ax=axs[0, 2], shrink=0.8, label="phase (rad)")
    else:
        for a in axs[0, 1:]:
            a.text(0.5, 0.5, "not reconstructed", transform=a.transAxes, ha="center")
    axs[0, 1].set_title(f"amplitude at Z = {z_um:.2f} um ({z_source})", fontsize=9)
    axs[0, 2].set_title(f"phase at Z = {z_um:.2f} um", fontsize=9)
    for a in axs[0]:
        a.set_xlabel("x (um)", fontsize=8)
        a.set_ylabel("y (um)", fontsize=8)
        a.tick_params(labelsize=7)

    ax = axs[1, 0]
    thumb = details.get("thumbnail")
    if thumb is not None:
        thumb = np.asarray(thumb, dtype=float)
        ax.imshow(thumb, cmap="magma")
        ax.set_title(f"per-site contrast ({thumb.shape[1]} x {thumb.shape[0]} sites)\n"
                     f"polarity {details.get('polarity', 0):+d}, cell fit "
                     f"{details.get('cell_score', math.nan):.2f}", fontsize=9)
        ax.set_xlabel("site m (lobe 1)", fontsize=8)
        ax.set_ylabel("site n (lobe 2)", fontsize=8)
    else:
        ax.text(0.5, 0.5, "no site thumbnail", transform=ax.transAxes, ha="center")
        ax.set_axis_off()
    ax = axs[1, 1]
    axes_bits = details.get("axes")
    if axes_bits:
        from holopose.pattern.code import code_stream
        code = code_stream(setup.pattern.code_bits).astype(int) * 2 - 1
        for k, a in enumerate(axes_bits):
            b = np.asarray(a["bits"], dtype=float)
            x = np.arange(len(b)) + 0.2 * k - 0.1
            colour = ("tab:blue", "tab:orange")[k % 2]
            ax.bar(x, b, width=0.4, color=colour, label=f"axis {k + 1}: soft bits")
            if info.get("decoded"):
                q = a["q0"] + a["direction"] * np.arange(len(b))
                inside = (q >= 0) & (q < len(code))
                ax.plot(x[inside], code[q[inside]] * 1.12, "_", color=colour, ms=7, mew=2,
                        label=f"axis {k + 1}: code at the decoded position")
        ax.set_ylim(-1.35, 2.1)  # head room for the legend above the bars
        ax.set_yticks([-1, -0.5, 0, 0.5, 1])
        ax.set_xlabel("coding line", fontsize=8)
        ax.set_ylabel("soft bit", fontsize=8)
        ax.legend(fontsize=6, loc="upper center", ncol=2)
        ax.set_title(f"code bits read: {info.get('bits_read', 0)}, margin "
                     f"{info.get('margin', 0.0):.1f} bits", fontsize=9)
    else:
        ax.text(0.5, 0.5, "no code bits read", transform=ax.transAxes, ha="center")
        ax.set_axis_off()
    ax = axs[1, 2]
    ax.set_axis_off()
    lines = [f"frame {record['frame']}, mode {record.get('mode') or '?'}"]
    if info.get("decoded"):
        lines += [f"decoded x = {info['x_um']:.4f} um", f"decoded y = {info['y_um']:.4f} um",
                  f"decoded alpha = {info['alpha_rad']:.6f} rad"]
    else:
        lines += textwrap.wrap(f"not decoded: {info['reason']}", 48)
    if record.get("decoded"):
        lines += ["", "in the pose file:", f"x = {record['x_um']:.4f} um",
                  f"y = {record['y_um']:.4f} um", f"z = {record['z_um']:.3f} um",
                  f"alpha = {record['alpha_rad']:.6f} rad"]
    if math.isfinite(info.get("pixel_um", math.nan)):
        lines += ["", f"pixel from the period: {info['pixel_um']:.4f} um "
                      f"(set-up {setup.pixel_um:.4f})"]
    ax.text(0.0, 1.0, "\n".join(lines), transform=ax.transAxes, va="top", ha="left",
            fontsize=8.5, family="monospace")
    if info.get("decoded"):
        head = (f"decoded x = {info['x_um']:.3f} um, y = {info['y_um']:.3f} um, "
                f"alpha = {info['alpha_rad']:.5f} rad")
    else:
        head = textwrap.shorten(f"not decoded: {info['reason']}", 110)
    fig.suptitle(f"{title}: frame {record['frame']}, {head}", fontsize=10)
    return _save(fig, path), info
