"""Commands on one hologram file: ``info`` and ``reconstruct``."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import click
import numpy as np

from holopose.cli.common import _emit, _friendly, _json_opt, _load_setup, _setup_opt


# ------------------------------------------------------------------------------------ info
@click.command()
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("--page", type=int, default=0, show_default=True, help="Page of a TIFF stack.")
@_setup_opt
@_json_opt
@_friendly
def info(file: str, page: int, setup_path: str | None, as_json: bool) -> None:
    """Shape, dtype, statistics and the detected off-axis carrier of a hologram FILE."""
    from holopose.io import read_image
    from holopose.optics import NoCarrierError, detect_carrier
    img = read_image(file, page=page)
    setup = _load_setup(setup_path)
    arr = img.astype(np.float64)
    if not np.isfinite(arr).all():
        raise ValueError(f"{file} contains NaN or infinite values")
    max_dn = np.iinfo(img.dtype).max if img.dtype.kind in "ui" else None
    sat = float((img >= max_dn).mean() * 100) if max_dn is not None else None
    rec: dict[str, Any] = {
        "file": file, "shape": list(img.shape), "dtype": str(img.dtype),
        "min": float(arr.min()), "max": float(arr.max()), "mean": float(arr.mean()),
        "std": float(arr.std()), "p1": float(np.percentile(arr, 1)),
        "p99": float(np.percentile(arr, 99)), "saturated_percent": sat}
    try:
        peak = detect_carrier(img, setup)
        rec["carrier"] = {"fx_cpp": peak.fx, "fy_cpp": peak.fy,
                          "magnitude_cpp": math.hypot(peak.fx, peak.fy),
                          "fringe_period_px": peak.fringe_period_px,
                          "angle_deg": math.degrees(math.atan2(peak.fy, peak.fx)),
                          "peak_to_median": peak.ratio, "source": peak.source,
                          "margin": peak.margin if math.isfinite(peak.margin) else None,
                          "width_bins": peak.width_bins,
                          "offset_from_setup_cpp": peak.offset_cpp,
                          "lattice_lobes_passed_over": [list(r) for r in peak.rejected]}
        ctext = (f"carrier   (fx, fy) = ({peak.fx:+.5f}, {peak.fy:+.5f}) cycles/px, "
                 f"|f| = {math.hypot(peak.fx, peak.fy):.4f}, fringe {peak.fringe_period_px:.3f}"
                 f" px, {peak.ratio:.0f}x the median spectrum, found {peak.source}"
                 f" ({peak.offset_cpp:.4f} cycles/px from the set-up's), {peak.margin:.1f}x the"
                 f" next peak" + (f"; passed over {len(peak.rejected)} stronger lattice lobe(s)"
                                  if peak.rejected else ""))
    except NoCarrierError as exc:
        rec["carrier"] = None
        rec["carrier_error"] = str(exc)
        ctext = f"carrier   none: {exc}"
    sat_text = "n/a" if sat is None else f"{sat:.3f} %"
    _emit(as_json, rec,
          f"{file}\nshape     {img.shape[0]} x {img.shape[1]} (rows x cols), {img.dtype}\n"
          f"values    min {rec['min']:g}, max {rec['max']:g}, mean {rec['mean']:.2f}, "
          f"std {rec['std']:.2f}, p1-p99 {rec['p1']:g}-{rec['p99']:g}\n"
          f"saturated {sat_text}\n{ctext}")


# ----------------------------------------------------------------------------- reconstruct
def _to_uint8(x: np.ndarray, lo: float | None = None, hi: float | None = None) -> np.ndarray:
    lo = float(np.percentile(x, 0.5)) if lo is None else lo
    hi = float(np.percentile(x, 99.5)) if hi is None else hi
    if hi <= lo:
        hi = lo + 1.0
    return np.clip((x - lo) / (hi - lo) * 255.0 + 0.5, 0, 255).astype(np.uint8)


@click.command()
@click.argument("file", type=click.Path(dir_okay=False))
@click.option("--z-um", type=float, required=True, help="Refocus distance Z, um.")
@click.option("--out", type=click.Path(dir_okay=False), required=True,
              help="recon.png (amplitude, plus recon_phase.png), .npz (complex field), .npy "
                   "or .tif (amplitude and phase pages).")
@click.option("--crop", type=int, default=None, help="Crop the spectrum to CROP x CROP.")
@click.option("--remove-tilt", is_flag=True, help="Remove the best-fit phase ramp.")
@click.option("--page", type=int, default=0, show_default=True)
@_setup_opt
@_json_opt
@_friendly
def reconstruct(file: str, z_um: float, out: str, crop: int | None, remove_tilt: bool,
                page: int, setup_path: str | None, as_json: bool) -> None:
    """Demodulate hologram FILE and refocus it by --z-um; write the field to --out."""
    import holopose
    from holopose.io import read_image, write_image
    from holopose.io.writers import atomic_path
    out_path = Path(out)
    suffix = out_path.suffix.lower()
    if suffix not in (".png", ".npz", ".npy", ".tif", ".tiff"):
        raise ValueError(f"--out must end in .png, .npz, .npy or .tif, got {out!r}")
    img = read_image(file, page=page)
    setup = _load_setup(setup_path, img.shape)
    field = holopose.demodulate(img, setup, crop=crop, remove_tilt=remove_tilt)
    field = holopose.propagate(field, z_um, setup)
    values = field.numpy()
    amp, phase = np.abs(values), np.angle(values)
    written = [str(out_path)]
    if suffix == ".png":
        write_image(out_path, _to_uint8(amp))
        phase_path = out_path.with_name(out_path.stem + "_phase.png")
        write_image(phase_path, _to_uint8(phase, -math.pi, math.pi))
        written.append(str(phase_path))
    elif suffix == ".npz":
        with atomic_path(out_path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, field=values, pixel_um=field.pixel_um, z_um=z_um,
                                    carrier_cpp=np.asarray(field.carrier_cpp),
                                    wavelength_um=setup.wavelength_um)
    elif suffix == ".npy":
        write_image(out_path, values)
    else:
        write_image(out_path, np.stack([amp, phase]).astype(np.float32))
    rec = {"file": file, "z_um": z_um, "out": written, "shape": list(values.shape),
           "pixel_um": field.pixel_um, "carrier_cpp": list(field.carrier_cpp or ())}
    _emit(as_json, rec, f"refocused {file} by Z = {z_um:g} um -> {', '.join(written)} "
                        f"({values.shape[0]} x {values.shape[1]}, {field.pixel_um:.4f} um/px)")
