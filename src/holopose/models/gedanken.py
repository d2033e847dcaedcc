"""GedankenNet-style spectral regressors: TinyGedanken (1, 2, 4 SPAF blocks) and GedankenNet.

A SPAF layer (spatial-Fourier layer, Huang et al. 2023) sums a spectral path -- rfft2, a
per-channel, per-mode complex (Hadamard) product on the two low-frequency corner blocks, irfft2
-- and a 1x1 convolution, then applies a PReLU; each layer is residual. A block holds two SPAF
layers (optionally sharing their spectral weights, as in GedankenNet's first five groups) and a
1x1 convolution, with a residual around the block. The regression head is the paper's: a last
1x1 convolution, adaptive average pooling to 16 x 16, flatten, a small MLP, one output (Z).
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

__all__ = ["SpectralHadamard", "SPAFLayer", "SPAFBlock", "GedankenRegressor"]


class SpectralHadamard(nn.Module):
    """x -> irfft2(W * rfft2(x)) on the corner blocks (|ky| < m, kx < m); other modes dropped.

    Weights: complex, one per channel and mode (shape (2 corners, C, m, m)), stored as real
    pairs. With m = H / 2 the blocks cover the whole rfft2 grid except the Nyquist column.
    """

    def __init__(self, channels: int, modes: int, size: int):
        super().__init__()
        if not 1 <= modes <= size // 2:
            raise ValueError(f"modes must be in 1..{size // 2} for a {size} input, got {modes}")
        self.channels, self.modes, self.size = channels, modes, size
        scale = 1.0 / channels
        self.weight = nn.Parameter(scale * torch.randn(2, channels, modes, modes, 2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        m = self.modes
        spec = torch.fft.rfft2(x, norm="ortho")
        wgt = torch.view_as_complex(self.weight)
        if 2 * m == h and m + 1 == spec.shape[-1]:
            # The corners tile the whole rfft2 grid but its Nyquist column: one product.
            full = torch.cat([wgt[0], wgt[1]], dim=1)
            out = torch.cat([spec[..., :m] * full, torch.zeros_like(spec[..., m:])], dim=-1)
        else:
            out = torch.zeros_like(spec)
            out[:, :, :m, :m] = spec[:, :, :m, :m] * wgt[0]
            out[:, :, h - m:, :m] = spec[:, :, h - m:, :m] * wgt[1]
        return torch.fft.irfft2(out, s=(h, w), norm="ortho")


class Pointwise(nn.Module):
    """A 1x1 convolution written as a matrix product over channels: the same maths as
    ``nn.Conv2d(cin, cout, 1)``, several times faster on CPU for these small widths."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(cout, cin))
        self.bias = nn.Parameter(torch.empty(cout))
        bound = 1.0 / math.sqrt(cin)
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        y = torch.matmul(self.weight, x.reshape(b, c, h * w)) + self.bias[:, None]
        return y.reshape(b, -1, h, w)


class ChannelPReLU(nn.Module):
    """PReLU with one slope per channel: ``nn.PReLU(C)``'s maths and parameter name."""

    def __init__(self, channels: int, init: float = 0.25):
        super().__init__()
        self.weight = nn.Parameter(torch.full((channels,), init))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.nn.functional.prelu(x, self.weight)


class SPAFLayer(nn.Module):
    """PReLU(spectral(x) + conv1x1(x)) + x."""

    def __init__(self, channels: int, spectral: SpectralHadamard):
        super().__init__()
        self.spectral = spectral
        self.pointwise = Pointwise(channels, channels)
        self.act = ChannelPReLU(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.act(self.spectral(x) + self.pointwise(x))


class SPAFBlock(nn.Module):
    """Two SPAF layers and a 1x1 convolution, with a residual around the block."""

    def __init__(self, channels: int, modes: int, size: int, share: bool):
        super().__init__()
        first = SpectralHadamard(channels, modes, size)
        second = first if share else SpectralHadamard(channels, modes, size)
        self.layers = nn.Sequential(SPAFLayer(channels, first), SPAFLayer(channels, second))
        self.mix = Pointwise(channels, channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.mix(self.layers(x))


def _coords(size: int, device: torch.device, dtype: torch.dtype) -> torch.Tensor:
    c = torch.linspace(-1.0, 1.0, size, device=device, dtype=dtype)
    yy, xx = torch.meshgrid(c, c, indexing="ij")
    return torch.stack([xx, yy])[None]


class GedankenRegressor(nn.Module):
    """Hologram crop (B, 1, S, S), standardised -> Z in normalised units (B,).

    Args:
        size: input side S (128 for TinyGedanken, 512 for GedankenNet).
        width: channels of the SPAF blocks (12 / 48).
        blocks: number of SPAF blocks.
        modes: corner-block side m for divisor 1 (default S / 2).
        divisors: per-block mode divisors (block k uses modes // divisors[k]).
        share_first: the first ``share_first`` blocks share the spectral weights of their two
            layers (GedankenNet: 5).
        head_hidden: width of the MLP after the 16 x 16 pooling.
    """

    def __init__(self, *, size: int = 128, width: int = 12, blocks: int = 1,
                 modes: int | None = None, divisors: Sequence[int] | None = None,
                 share_first: int = 0, head_hidden: int = 16, pool: int = 16):
        super().__init__()
        modes = size // 2 if modes is None else modes
        divisors = list(divisors) if divisors is not None else [1] * blocks
        if len(divisors) != blocks:
            raise ValueError(f"{blocks} blocks need {blocks} mode divisors, got {divisors}")
        self.size, self.width = size, width
        self.lift = nn.Sequential(Pointwise(3, width * 2), ChannelPReLU(width * 2),
                                  Pointwise(width * 2, width))
        self.blocks = nn.Sequential(*[
            SPAFBlock(width, max(1, modes // d), size, share=k < share_first)
            for k, d in enumerate(divisors)])
        self.last = Pointwise(width, width)
        self.pool = nn.AdaptiveAvgPool2d(pool)
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(width * pool * pool, head_hidden),
                                  ChannelPReLU(head_hidden), nn.Linear(head_hidden, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != 1 or x.shape[-1] != self.size or x.shape[-2] != self.size:
            raise ValueError(f"expected input (B, 1, {self.size}, {self.size}), got "
                             f"{tuple(x.shape)}")
        coords = _coords(self.size, x.device, x.dtype).expand(x.shape[0], -1, -1, -1)
        h = self.lift(torch.cat([x, coords], dim=1))
        h = self.last(self.blocks(h))
        return self.head(self.pool(h)).squeeze(1)


def parameter_table(model: nn.Module) -> list[tuple[str, int]]:
    """(top-level module name, parameter count) rows, for the README table."""
    rows = []
    for name, child in model.named_children():
        seen = set()
        n = 0
        for p in child.parameters():
            if id(p) not in seen:
                seen.add(id(p))
                n += p.numel()
        rows.append((name, n))
    return rows


def count_parameters(model: nn.Module) -> int:
    """Distinct parameters (shared weights counted once)."""
    return sum(p.numel() for p in model.parameters())


_ = math  # keep the import for doc examples
