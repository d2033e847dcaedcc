"""ONNX export of the Z networks (standardised crops in, normalised Z out)."""
from __future__ import annotations

import json
import os
from pathlib import Path

import torch

from holopose.models.store import load_model

__all__ = ["export_onnx"]


def export_onnx(model: str | os.PathLike[str], path: str | os.PathLike[str], *,
                batch: int = 1) -> Path:
    """Write the network of ``model`` (a name or path) as ONNX, atomically.

    The graph takes standardised crops (B, 1, S, S) float32 (see
    :func:`holopose.models.standardise_crops`) and returns the normalised Z (B,): Z in um is
    z_mid + z_half * output, with z_mid, z_half from the model's JSON (written beside the
    .onnx as its metadata_props too). The graph holds the network only: a calibrated model's
    correction (:mod:`holopose.models.calibrate`) is applied after it, to Z in um; its knots
    and offsets are in the metadata_props as ``calibration`` (JSON).
    """
    try:
        import onnx
    except ImportError as exc:
        raise ImportError("ONNX export needs the 'onnx' extra: pip install 'holopose[onnx]'"
                          ) from exc
    zmodel = load_model(model)
    zmodel.eval()
    size = zmodel.input_size
    dummy = torch.zeros(batch, 1, size, size)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name("." + path.name + ".part")
    import contextlib
    import io
    with contextlib.redirect_stdout(io.StringIO()):  # the exporter prints progress
        torch.onnx.export(zmodel.net, (dummy,), str(tmp), input_names=["crops"],
                          output_names=["z_normalised"], dynamo=True, optimize=True)
    proto = onnx.load(str(tmp))
    props = [("arch", zmodel.arch), ("z_mid_um", str(zmodel.z_mid)),
             ("z_half_um", str(zmodel.z_half))]
    if zmodel.calibration is not None:
        props.append(("calibration", json.dumps(zmodel.calibration.to_dict())))
    for key, value in props:
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.save(proto, str(tmp))
    for extra in tmp.parent.glob(tmp.name + ".data"):
        extra.unlink()
    os.replace(tmp, path)
    return path
