"""Model files: weights in safetensors, everything else in JSON beside them. Never pickle."""
from __future__ import annotations

import json
import os
import subprocess
from importlib import resources
from pathlib import Path
from typing import Any

from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from holopose.models.registry import ARCHITECTURES, ZModel

__all__ = ["save_model", "load_model", "shipped_models", "git_commit", "read_state",
           "model_paths", "write_model_files"]

FORMAT = "holopose-z-model"


def git_commit() -> str | None:
    """The current git commit of the source tree, if any."""
    try:
        root = Path(__file__).resolve().parents[3]
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def model_paths(path: str | os.PathLike[str]) -> tuple[Path, Path]:
    """(weights, metadata) paths of a model given by either file, their common stem, or a
    folder that holds ``model.safetensors`` and ``model.json`` (what ``holopose adapt``
    writes)."""
    p = Path(path)
    if p.is_dir():
        p = p / "model"
    stem = p.with_suffix("") if p.suffix in (".safetensors", ".json") else p
    return stem.with_suffix(".safetensors"), stem.with_suffix(".json")


def write_model_files(net: Any, meta: dict[str, Any], path: str | os.PathLike[str],
                      file_metadata: dict[str, str]) -> Path:
    """Write a network's weights (``path.safetensors``, with ``file_metadata`` in its header)
    and ``meta`` (``path.json``) atomically. Returns the weights path."""
    weights, meta_path = model_paths(path)
    weights.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in net.state_dict().items()}
    tmp_w = weights.with_name("." + weights.name + ".part")
    tmp_m = meta_path.with_name("." + meta_path.name + ".part")
    save_file(state, str(tmp_w), metadata=file_metadata)
    tmp_m.write_text(json.dumps(meta, indent=2, default=str))
    os.replace(tmp_w, weights)
    os.replace(tmp_m, meta_path)
    return weights


def save_model(model: ZModel, path: str | os.PathLike[str], **extra: Any) -> Path:
    """Write ``path.safetensors`` and ``path.json`` atomically. Returns the weights path."""
    meta = {"format": FORMAT, "arch": model.arch, "z_range_um": list(model.z_range_um),
            "input_size": model.input_size, "input_standardisation": "per-crop mean/std",
            "output": "Z = z_mid + z_half * net(x)", **model.metadata, **extra}
    return write_model_files(model.net, meta, path, {"format": FORMAT, "arch": model.arch})


def read_state(weights: Path) -> dict:
    """Tensors of a safetensors file (never unpickled); ValueError if it is not one."""
    try:
        return load_file(str(weights))
    except (SafetensorError, OSError, ValueError) as exc:
        raise ValueError(f"{weights} is not a readable safetensors file: {exc}") from exc


def shipped_models() -> dict[str, Path]:
    """Models shipped inside the package: name -> weights path."""
    out = {}
    data = resources.files("holopose") / "data"
    try:
        for entry in data.iterdir():
            if entry.name.endswith(".safetensors"):
                out[entry.name[:-len(".safetensors")]] = Path(str(entry))
    except (FileNotFoundError, NotADirectoryError):
        pass
    return out


def load_model(name_or_path: str | os.PathLike[str], *, device: str | None = None) -> ZModel:
    """A shipped model by name (e.g. "tinygedanken-1") or a saved model by path, in eval mode
    and frozen for inference (:meth:`ZModel.freeze`).

    Raises:
        FileNotFoundError: no such model.
        ValueError: the file is not a holopose model (wrong format, unknown architecture,
            mismatching tensors). Nothing is ever unpickled.
    """
    shipped = shipped_models()
    key = str(name_or_path)
    weights, meta_path = model_paths(shipped[key] if key in shipped else name_or_path)
    if not weights.exists():
        known = ", ".join(sorted(shipped)) or "none"
        raise FileNotFoundError(f"no model {key!r}: neither a shipped model ({known}) nor a "
                                f"file {weights}")
    if not meta_path.exists():
        raise ValueError(f"{weights} has no {meta_path.name} beside it: not a holopose model")
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{meta_path} is not valid JSON: {exc}") from exc
    if meta.get("format") != FORMAT or meta.get("arch") not in ARCHITECTURES:
        raise ValueError(f"{meta_path} does not describe a holopose Z model (format "
                         f"{meta.get('format')!r}, arch {meta.get('arch')!r})")
    state = read_state(weights)
    model = ZModel(meta["arch"], tuple(meta["z_range_um"]), metadata=meta)
    expected = model.net.state_dict()
    if set(state) != set(expected) or any(state[k].shape != expected[k].shape for k in state):
        raise ValueError(f"{weights} does not hold {meta['arch']} weights (tensor names or "
                         f"shapes differ)")
    model.net.load_state_dict(state)
    if device:
        model.to(device)
    return model.freeze()

