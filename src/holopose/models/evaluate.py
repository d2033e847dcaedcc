"""Evaluation of Z models on a held-out dataset: paper Table 1 and Fig. 3."""
from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch

from holopose.models.crops import crop_grid, random_crops
from holopose.models.store import load_model
from holopose.simulate.dataset import finished_rows

__all__ = ["evaluate_models", "error_stats"]


def error_stats(err: np.ndarray, z_true: np.ndarray | None = None, bin_um: float = 10.0
                ) -> dict[str, float]:
    """MAE, RMSE, max |error| and the 95th percentile (um).

    With ``z_true``, the RMSE is also split in two: ``bias_rms_um``, the RMS of the mean error
    in bins of ``bin_um`` of true Z (the systematic part, which averaging crops cannot remove),
    and ``scatter_rms_um``, the RMS about those means (bias^2 + scatter^2 = RMSE^2).
    """
    a = np.abs(err)
    out = {"mae_um": float(a.mean()), "rmse_um": float(np.sqrt((a ** 2).mean())),
           "max_um": float(a.max()), "p95_um": float(np.percentile(a, 95)), "n": int(a.size)}
    if z_true is not None:
        z = np.asarray(z_true, dtype=np.float64)
        bins = np.floor((z - z.min()) / bin_um).astype(int)
        means = np.bincount(bins, weights=err) / np.maximum(np.bincount(bins), 1)
        bias = means[bins]
        out["bias_rms_um"] = float(np.sqrt((bias ** 2).mean()))
        out["scatter_rms_um"] = float(np.sqrt(((err - bias) ** 2).mean()))
    return out


def evaluate_models(dataset: str | os.PathLike[str], models: list[str], *,
                    out: str | os.PathLike[str] | None = None, limit: int | None = None,
                    grid: int = 7, seed: int = 0, progress: bool = True) -> dict[str, Any]:
    """Errors of each model on ``dataset`` (an HDF5 set of holograms with Z labels).

    Two protocols per hologram: "one-crop" (the paper's: one random 128 x 128 crop, seeded by
    (seed, row)) and "default" (the median over a grid x grid grid of crops).

    A calibrated model (:mod:`holopose.models.calibrate`) is reported twice from the same
    predictions: as it is, and as ``"<name> (uncalibrated)"``.

    ``models`` may also name "talbot": the Talbot phases of the lattice lobes
    (:class:`holopose.pattern.lobes.LobeMeter`) on the whole frame, with the dataset's set-up.
    It needs at least 16 periods, so it has no one-crop figure (NaN); its "default" is the
    full frame.
    """
    with h5py.File(dataset, "r") as f:
        rows = finished_rows(f)
        if limit is not None:
            rows = rows[:limit]
        holos = f["holograms"]
        z_true = f["poses"]["z_um"][rows]
        frames = np.stack([holos[int(r)] for r in rows])
        spec = json.loads(f.attrs.get("spec", "{}"))
    from tqdm.auto import tqdm
    results: dict[str, Any] = {"dataset": str(dataset), "n": int(len(rows)), "spec": spec,
                               "models": {}}
    per_holo: dict[str, dict[str, np.ndarray]] = {}
    for name in models:
        if name == "talbot":
            z = _talbot(dataset, frames, progress)
            nan = np.full(len(rows), np.nan)
            per_holo[name] = {"one": nan, "default": z}
            ok = np.isfinite(z)
            results["models"][name] = {"arch": "talbot (lattice lobes, full frame)",
                                       "z_range_um": None,
                                       "one_crop": dict.fromkeys(error_stats(z_true), None),
                                       "default": error_stats((z - z_true)[ok], z_true[ok]),
                                       "default_crops": 0, "failed": int((~ok).sum())}
            continue
        model = load_model(name)
        size = model.input_size
        one, multi = np.empty(len(rows)), np.empty(len(rows))
        raw_one, raw_multi = np.empty(len(rows)), np.empty(len(rows))
        cal = model.calibration
        corners_grid = crop_grid(frames.shape[-2:], size, grid)
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for k in tqdm(range(len(rows)), desc=name, unit="holo", disable=not progress):
                img = torch.from_numpy(frames[k])
                (r, c), = random_crops(frames.shape[-2:], size, 1, [seed, int(rows[k])])
                corners = [(r, c)] + corners_grid
                batch = torch.stack([img[a:a + size, b:b + size] for a, b in corners])
                z_raw = model.predict_crops(batch, raw=True)
                z = cal.apply(z_raw) if cal is not None else z_raw
                one[k], multi[k] = z[0], float(np.median(z[1:]))
                raw_one[k], raw_multi[k] = z_raw[0], float(np.median(z_raw[1:]))
        entries = [(name, one, multi)]
        if cal is not None:
            entries.append((f"{name} (uncalibrated)", raw_one, raw_multi))
        for key, p1, pm in entries:
            per_holo[key] = {"one": p1, "default": pm}
            results["models"][key] = {
                "arch": model.arch, "label": _label(name, model) + key[len(name):],
                "z_range_um": list(model.z_range_um),
                "calibration": (model.metadata["calibration"].get("fit")
                                if key == name and cal is not None else None),
                "one_crop": error_stats(p1 - z_true, z_true),
                "default": error_stats(pm - z_true, z_true),
                "default_crops": len(corners_grid)}
    lines = ["| model | one-crop MAE (nm) | one-crop max (nm) | default MAE (nm) | "
             "default max (nm) | default bias / scatter RMS (nm) |",
             "| --- | --- | --- | --- | --- | --- |"]
    def nm(v: float | None) -> str:
        return "n/a" if v is None else f"{v * 1e3:.0f}"
    for name, r in results["models"].items():
        d = r["default"]
        lines.append(f"| {name} | {nm(r['one_crop']['mae_um'])} | "
                     f"{nm(r['one_crop']['max_um'])} | {nm(d['mae_um'])} | {nm(d['max_um'])} "
                     f"| {nm(d.get('bias_rms_um'))} / {nm(d.get('scatter_rms_um'))} |")
    results["table"] = "\n".join(lines)
    if out is not None:
        _write_outputs(Path(out), rows, z_true, per_holo, results)
    return results


def _label(name: str, model: Any) -> str:
    """A short name for plots: a shipped model's name, else its architecture and folder."""
    from holopose.models.store import shipped_models
    if name in shipped_models():
        return name
    p = Path(name)
    return f"{model.arch} ({p.parent.name or p.stem})"


def _talbot(dataset: str | os.PathLike[str], frames: np.ndarray, progress: bool) -> np.ndarray:
    from tqdm.auto import tqdm

    from holopose.optics.setup import SetUp
    from holopose.pattern.lobes import LobeMeter
    with h5py.File(dataset, "r") as f:
        setup = SetUp.from_dict(json.loads(f.attrs["setup"]))
    meter = LobeMeter(setup, tuple(frames.shape[-2:]))
    z = np.empty(len(frames))
    for k in tqdm(range(len(frames)), desc="talbot", unit="holo", disable=not progress):
        res = meter.measure(frames[k])
        z[k] = res.z_um if res.found else np.nan
    return z


def _write_outputs(out: Path, rows: np.ndarray, z_true: np.ndarray,
                   per_holo: dict[str, dict[str, np.ndarray]], results: dict[str, Any]) -> None:
    from holopose.optics.setup import atomic_write_bytes
    out.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    w = csv.writer(buf)
    buf.write("# units: um\n")
    header = ["row", "z_true_um"]
    for name in per_holo:
        header += [f"{name}_one_crop_um", f"{name}_default_um"]
    w.writerow(header)
    for k, r in enumerate(rows):
        line = [int(r), f"{z_true[k]:.4f}"]
        for name in per_holo:
            line += [f"{per_holo[name]['one'][k]:.4f}", f"{per_holo[name]['default'][k]:.4f}"]
        w.writerow(line)
    atomic_write_bytes(out / "errors.csv", buf.getvalue().encode())
    atomic_write_bytes(out / "table1.md", (results["table"] + "\n").encode())
    atomic_write_bytes(out / "results.json", json.dumps(results, indent=2).encode())
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(per_holo), figsize=(6 * len(per_holo), 3.6), squeeze=False)
    for ax, (name, pred) in zip(axes[0], per_holo.items()):
        r = results["models"][name]
        if r["one_crop"]["mae_um"] is not None:
            ax.plot(z_true, np.abs(pred["one"] - z_true), ".", ms=2, alpha=0.6,
                    label=f"one crop: MAE {r['one_crop']['mae_um'] * 1e3:.0f} nm, max "
                          f"{r['one_crop']['max_um'] * 1e3:.0f} nm")
        what = f"{r['default_crops']} crops" if r["default_crops"] else "full frame"
        ax.plot(z_true, np.abs(pred["default"] - z_true), ".", ms=2, alpha=0.6,
                label=f"{what}: MAE {r['default']['mae_um'] * 1e3:.0f} nm, "
                      f"max {r['default']['max_um'] * 1e3:.0f} nm")
        ax.set_xlabel("Z label (um)")
        ax.set_ylabel("|error| (um)")
        ax.set_title(f"{r.get('label', name)} on {len(z_true)} test holograms", fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    tmp = out / ".fig3.part.png"
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    os.replace(tmp, out / "fig3.png")
