"""Architectures by name, and the model wrapper that knows its units."""
from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
import torch
from torch import nn

from holopose.models.baselines import MobileNetRegressor, TinyViTRegressor
from holopose.models.correction import ZCalibration
from holopose.models.gedanken import GedankenRegressor

__all__ = ["ARCHITECTURES", "build_network", "ZModel", "standardise_crops"]

ARCHITECTURES: dict[str, dict[str, Any]] = {
    "tinygedanken-1": {"kind": "gedanken", "size": 128, "width": 12, "blocks": 1},
    "tinygedanken-2": {"kind": "gedanken", "size": 128, "width": 12, "blocks": 2},
    "tinygedanken-4": {"kind": "gedanken", "size": 128, "width": 12, "blocks": 4},
    "gedankennet": {"kind": "gedanken", "size": 512, "width": 48, "blocks": 8, "modes": 256,
                    "divisors": [1, 1, 2, 2, 2, 4, 4, 4], "share_first": 5},
    "mobilenet": {"kind": "mobilenet", "size": 128},
    "tvit": {"kind": "tvit", "size": 128},
}


def build_network(arch: str) -> nn.Module:
    """The bare network of a named architecture (see :data:`ARCHITECTURES`)."""
    if arch not in ARCHITECTURES:
        raise ValueError(f"unknown architecture {arch!r}; choose one of "
                         f"{', '.join(ARCHITECTURES)}")
    cfg = dict(ARCHITECTURES[arch])
    kind = cfg.pop("kind")
    if kind == "gedanken":
        return GedankenRegressor(**cfg)
    if kind == "mobilenet":
        return MobileNetRegressor(**cfg)
    return TinyViTRegressor(**cfg)


def standardise_crops(crops: torch.Tensor) -> torch.Tensor:
    """(N, S, S) raw crops -> (N, 1, S, S) float32, zero mean and unit std per crop."""
    x = crops.float()
    mean = x.mean(dim=(-2, -1), keepdim=True)
    std = x.std(dim=(-2, -1), keepdim=True).clamp_min(1e-3)
    return ((x - mean) / std).unsqueeze(1)


class ZModel(nn.Module):
    """A Z regressor with its units: raw hologram crops in, Z in micrometres out.

    Attributes:
        arch: architecture name.
        z_range_um: (min, max) of the training labels; predictions outside are
            extrapolations (a warning is issued).
        input_size: crop side S.
        metadata: everything saved beside the weights (set-up, recipe, seeds, commit).
        calibration: the correction of the network's systematic Z error, or None
            (:mod:`holopose.models.calibrate`; read from ``metadata["calibration"]``).
    """

    def __init__(self, arch: str, z_range_um: tuple[float, float],
                 metadata: dict[str, Any] | None = None):
        super().__init__()
        self.arch = arch
        self.net = build_network(arch)
        self.z_range_um = (float(z_range_um[0]), float(z_range_um[1]))
        if not self.z_range_um[0] < self.z_range_um[1]:
            raise ValueError(f"z_range_um must be (min, max) with min < max, got {z_range_um}")
        self.input_size = int(ARCHITECTURES[arch]["size"])
        self.metadata = dict(metadata or {})
        cal = self.metadata.get("calibration")
        self.calibration = ZCalibration.from_dict(cal) if cal is not None else None
        # The inference-only copy (see freeze()), kept out of the module tree so that it never
        # reaches a state dict, with the stamps of the weights it was built from.
        object.__setattr__(self, "_frozen", None)
        object.__setattr__(self, "_frozen_stamps", None)
        object.__setattr__(self, "_frozen_device", None)

    @property
    def training_setup(self) -> "SetUp | None":
        """The set-up the model's training holograms were simulated with (None if unknown)."""
        from holopose.optics.setup import SetUp
        return SetUp.from_training_record(self.metadata.get("setup"))

    def setup_differences(self, setup: "SetUp") -> list[str]:
        """What in ``setup`` differs from the training set-up and changes what a raw crop looks
        like (:meth:`SetUp.imaging_differences`); one line each, "field: this set-up vs
        training". Empty when they match or the training set-up is unknown."""
        train = self.training_setup
        return [] if train is None else setup.imaging_differences(train)

    @property
    def z_mid(self) -> float:
        return 0.5 * (self.z_range_um[0] + self.z_range_um[1])

    @property
    def z_half(self) -> float:
        return 0.5 * (self.z_range_um[1] - self.z_range_um[0])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Standardised crops (B, 1, S, S) -> normalised Z (B,) (Z = z_mid + z_half * out).

        In eval mode without autograd, a frozen model (:meth:`freeze`) runs its inference-only
        copy; otherwise the network itself runs."""
        if not torch.is_grad_enabled():
            frozen = self._current_frozen()
            if frozen is not None:
                return frozen(x)
        return self.net(x)

    def _current_frozen(self) -> nn.Module | None:
        """The frozen copy, rebuilt first if the weights moved since it was built (see
        :meth:`freeze`); None when there is none or the model is in training mode."""
        if self._frozen is None or self.training:
            return None
        if self._weight_stamps() != self._frozen_stamps[1]:
            self.freeze()  # the weights moved (load_state_dict, an in-place edit, .to())
        return self._frozen

    def _weight_tensors(self) -> list[torch.Tensor]:
        """The network's parameters and buffers (a shared one more than once), by a plain walk
        of the module tree: what ``parameters()`` and ``buffers()`` yield, without building
        their names, several times faster (it runs on every frozen call)."""
        out: list[torch.Tensor] = []
        stack: list[nn.Module] = [self.net]
        while stack:
            module = stack.pop()
            out += module._parameters.values()
            out += module._buffers.values()
            stack += module._modules.values()
        return [t for t in out if t is not None]

    def _weight_stamps(self, tensors: list[torch.Tensor] | None = None
                       ) -> list[tuple[int, int, int, torch.device]]:
        """Which tensors the weights are, where their data lie and their version counters.
        The ids stay unique while :attr:`_frozen_stamps` holds the tensors."""
        tensors = self._weight_tensors() if tensors is None else tensors
        return [(id(t), t._version, t.data_ptr(), t.device) for t in tensors]

    def freeze(self) -> "ZModel":
        """Precompute the network's weight-only terms for inference (eval mode, no autograd),
        where the architecture allows it (the spectral networks:
        :class:`~holopose.models.gedanken.FrozenGedanken`, 0.84 to 0.87 times the
        network's batch-1 time on a CPU); a no-op for the others. Returns the model, now in
        eval mode.

        The copy is rebuilt when the weights' tensors or their version counters change, and
        dropped by ``train()``. An update that moves neither (the fused Adam step, in
        torch 2.13) needs another ``freeze()``; training never uses the copy.
        """
        self.eval()
        frozen = self.net.frozen() if hasattr(self.net, "frozen") else None
        tensors = self._weight_tensors()
        # (tensors, stamps): holding the tensors keeps their ids from being reused. The copy is
        # set last, so that whoever sees it sees its stamps.
        object.__setattr__(self, "_frozen_stamps", (tensors, self._weight_stamps(tensors)))
        object.__setattr__(self, "_frozen_device", next(self.parameters()).device)
        object.__setattr__(self, "_frozen", frozen)
        return self

    @property
    def inference_network(self) -> nn.Module:
        """What runs in eval mode without autograd: the frozen copy, else the network."""
        return self._frozen if self._frozen is not None else self.net

    @property
    def is_frozen(self) -> bool:
        """Whether inference runs the precomputed copy (see :meth:`freeze`)."""
        return self._frozen is not None

    def train(self, mode: bool = True) -> "ZModel":
        if mode:
            object.__setattr__(self, "_frozen", None)
            object.__setattr__(self, "_frozen_stamps", None)
        return super().train(mode)

    def to_um(self, out: torch.Tensor) -> torch.Tensor:
        return self.z_mid + self.z_half * out

    def to_normalised(self, z_um: torch.Tensor) -> torch.Tensor:
        return (z_um - self.z_mid) / self.z_half

    def check_crops(self, crops: Any) -> torch.Tensor:
        """Validate raw crops (N, S, S) or (S, S) and return them as a float tensor."""
        s = self.input_size
        if isinstance(crops, np.ndarray):
            if crops.dtype.kind not in "uif":
                raise TypeError(f"crops must be uint8/uint16/float, got dtype {crops.dtype}")
            t = torch.from_numpy(np.ascontiguousarray(crops))
        elif isinstance(crops, torch.Tensor):
            if crops.is_complex() or crops.dtype == torch.bool:
                raise TypeError(f"crops must be real numbers, got {crops.dtype}")
            t = crops
        else:
            raise TypeError(f"crops must be a numpy array or torch tensor, got "
                            f"{type(crops).__name__}")
        if t.ndim == 2:
            t = t[None]
        if t.ndim != 3 or tuple(t.shape[-2:]) != (s, s):
            raise ValueError(f"{self.arch} takes crops of {s} x {s} pixels, shaped (N, {s}, {s})"
                             f"; got {tuple(t.shape)}")
        integral = not t.is_floating_point()
        t = t.float()
        # Integers are finite as floats. A sum is finite only if every term is (an infinity or
        # a NaN makes it one); finite terms can still overflow it, so a non-finite sum takes
        # the exact look (an element-wise test, several times slower than the sum).
        if (not integral and not math.isfinite(t.sum().item())
                and not bool(torch.isfinite(t).all())):
            raise ValueError("crops contain NaN or infinite values")
        return t

    @torch.inference_mode()
    def predict_crops(self, crops: Any, *, batch_size: int = 256, raw: bool = False
                      ) -> np.ndarray:
        """Z (um) of each raw hologram crop (N, S, S) (uint8, uint16 or float), through the
        model's calibration if it has one (``raw=True``: the network's own Z)."""
        t = self.check_crops(crops)
        frozen = self._current_frozen()
        if frozen is not None and not (self._forward_hooks or self._forward_pre_hooks):
            # Frozen (what load_model returns): the copy has no modes to switch, and its
            # weights were just checked; call it directly.
            run, device, was_training = frozen, self._frozen_device, None
        else:
            was_training = self.training
            self.eval()
            run, device = self, next(self.parameters()).device
        if 0 < len(t) <= batch_size:  # one batch (a single crop): no slicing, no concatenation
            z = self.to_um(run(standardise_crops(t.to(device)))).cpu()
        else:
            z = torch.cat([self.to_um(run(standardise_crops(t[start:start + batch_size]
                                                            .to(device)))).cpu()
                           for start in range(0, len(t), batch_size)])
        if was_training is not None:
            self.train(was_training)
        z = z.double().numpy()
        if self.calibration is not None and not raw:
            z = self.calibration.apply(z)
        lo, hi = self.z_range_um
        if ((z < lo) | (z > hi)).any():
            warnings.warn(f"{int(((z < lo) | (z > hi)).sum())} prediction(s) fall outside the "
                          f"training range {self.z_range_um} um: extrapolated", stacklevel=2)
        return z
