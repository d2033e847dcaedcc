"""GedankenNet-style spectral regressors: TinyGedanken (1, 2, 4 SPAF blocks) and GedankenNet.

A SPAF layer (spatial-Fourier layer, Huang et al. 2023) sums a spectral path -- rfft2, a
per-channel, per-mode complex (Hadamard) product on the two low-frequency corner blocks, irfft2
-- and a 1x1 convolution, then applies a PReLU; each layer is residual. A block holds two SPAF
layers (optionally sharing their spectral weights, as in GedankenNet's first five groups) and a
1x1 convolution, with a residual around the block. The regression head is the paper's: a last
1x1 convolution, adaptive average pooling to 16 x 16, flatten, batch normalisation (a departure
from the paper, which does not describe one: see the head below), a small MLP, one output (Z).
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch
from torch import nn

__all__ = ["SpectralHadamard", "SPAFLayer", "SPAFBlock", "GedankenRegressor", "FrozenGedanken"]


class _WeightCache:
    """A value derived from some weights alone, kept while they stay the same.

    Used only without autograd, outside graph tracing (compile, ONNX export) and on the CPU (on
    a GPU the rebuild is cheap and a check would synchronise). "The same" is checked exactly:
    same tensors, same version counters and equal values against a snapshot. The values are
    compared too because some in-place updates do not move the version counter (the fused Adam
    step does not, in torch 2.13).
    """

    def __init__(self) -> None:
        self._entry: tuple[list[torch.Tensor], list[tuple[Any, ...]], list[torch.Tensor],
                           torch.Tensor] | None = None

    def get(self, tensors: list[torch.Tensor], build: Any) -> torch.Tensor:
        if (torch.is_grad_enabled() or torch.compiler.is_compiling()
                or torch.onnx.is_in_onnx_export()
                or any(t.device.type != "cpu" for t in tensors)):
            return build()
        stamps = [(t._version, t.data_ptr(), t.dtype, tuple(t.shape)) for t in tensors]
        entry = self._entry
        if (entry is not None and len(entry[0]) == len(tensors)
                and all(a is b for a, b in zip(entry[0], tensors)) and entry[1] == stamps
                and all(torch.equal(snap, t) for snap, t in zip(entry[2], tensors))):
            return entry[3]
        value = build()
        self._entry = (list(tensors), stamps, [t.detach().clone() for t in tensors], value)
        return value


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
        self.weight = nn.Parameter(torch.randn(2, channels, modes, modes, 2) / channels)

    def full_grid_weight(self) -> torch.Tensor:
        """The weights on the whole rfft2 grid (C, S, S/2 + 1), complex, zero elsewhere (as
        real pairs (C, S, S/2 + 1, 2) during an ONNX export). One pass over the weights, not
        over the batch; used where autograd records the product (training)."""
        m, s = self.modes, self.size
        if 2 * m == s:
            real = nn.functional.pad(torch.cat([self.weight[0], self.weight[1]], dim=1),
                                     (0, 0, 0, 1))
        else:
            real = self.weight.new_zeros(self.channels, s, s // 2 + 1, 2)
            real[:, :m, :m] = self.weight[0]
            real[:, s - m:, :m] = self.weight[1]
        return real if torch.onnx.is_in_onnx_export() else torch.view_as_complex(real)

    def forward(self, x: torch.Tensor, dc: torch.Tensor | None = None) -> torch.Tensor:
        """Filter x (B, C, S, S); ``dc`` (C,) is added to every pixel of the output (a constant
        is the DC mode alone, so it costs nothing in the spectrum)."""
        h, w = x.shape[-2:]
        if torch.onnx.is_in_onnx_export():
            return self._real_forward(x, dc)
        spec = torch.fft.rfft2(x, norm="ortho")
        # In place when nothing records the product (autograd would need the spectrum).
        if torch.is_grad_enabled():
            spec = spec * self.full_grid_weight()
        else:
            self._filter_in_place(spec)
        if dc is not None:
            # ortho norm: a DC coefficient d gives d / sqrt(H W) on every pixel.
            spec[..., 0, 0] += dc * math.sqrt(h * w)
        return torch.fft.irfft2(spec, s=(h, w), norm="ortho")

    def _filter_in_place(self, spec: torch.Tensor) -> None:
        """spec (B, C, S, S/2 + 1) *= the full-grid weights, without building them: each
        corner block is multiplied where it lies and the dropped modes are zeroed."""
        m, rows = self.modes, spec.shape[-2]
        blocks = torch.view_as_complex(self.weight)
        spec[..., :m, :m].mul_(blocks[0])
        spec[..., rows - m:, :m].mul_(blocks[1])
        spec[..., m:rows - m, :m].zero_()
        spec[..., m:].zero_()

    def _real_forward(self, x: torch.Tensor, dc: torch.Tensor | None) -> torch.Tensor:
        """The same maths in real arithmetic, for the ONNX export (ONNX has no complex type)."""
        h, w = x.shape[-2:]
        s = torch.view_as_real(torch.fft.rfft2(x, norm="ortho"))
        wgt = self.full_grid_weight()
        sr, si, wr, wi = s[..., 0], s[..., 1], wgt[..., 0], wgt[..., 1]
        out = torch.view_as_complex(
            torch.stack([sr * wr - si * wi, sr * wi + si * wr], dim=-1).contiguous())
        y = torch.fft.irfft2(out, s=(h, w), norm="ortho")
        return y if dc is None else y + dc[:, None, None]


def _mix(weight: torch.Tensor, x: torch.Tensor, add: torch.Tensor | None = None,
         bias: torch.Tensor | None = None) -> torch.Tensor:
    """weight (Co, Ci) applied over the channels of x (B, Ci, H, W), plus ``add``
    (B, Co, H, W) and ``bias`` (Co,), in one batched matrix product."""
    b, c, h, w = x.shape
    x3 = x.reshape(b, c, h * w)
    w3 = weight.expand(b, -1, -1)
    if add is None and bias is None:
        return torch.bmm(w3, x3).reshape(b, -1, h, w)
    base = add.reshape(b, -1, h * w) if add is not None else None
    if bias is not None:
        base = bias[None, :, None] if base is None else base + bias[None, :, None]
    return torch.baddbmm(base, w3, x3).reshape(b, -1, h, w)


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
        return _mix(self.weight, x, bias=self.bias)


class SPAFLayer(nn.Module):
    """PReLU(spectral(x) + conv1x1(x)) + x."""

    def __init__(self, channels: int, spectral: SpectralHadamard):
        super().__init__()
        self.spectral = spectral
        self.pointwise = Pointwise(channels, channels)
        self.act = nn.PReLU(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # The 1x1 convolution's bias rides on the spectral path's DC mode, and its product is
        # accumulated onto the spectral output in place. The in-place ops' gradients need
        # their inputs only, never the overwritten values, and each saves a pass through
        # memory, which (not arithmetic) bounds this network on a CPU.
        y = self.spectral(x, dc=self.pointwise.bias)
        b, c, h, w = x.shape
        y.view(b, c, h * w).baddbmm_(self.pointwise.weight.expand(b, -1, -1),
                                     x.reshape(b, c, h * w))
        return self.act(y).add_(x)


class SPAFBlock(nn.Module):
    """Two SPAF layers and a 1x1 convolution, with a residual around the block."""

    def __init__(self, channels: int, modes: int, size: int, share: bool):
        super().__init__()
        first = SpectralHadamard(channels, modes, size)
        second = first if share else SpectralHadamard(channels, modes, size)
        self.layers = nn.Sequential(SPAFLayer(channels, first), SPAFLayer(channels, second))
        self.mix = Pointwise(channels, channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = self.layers(x)
        return _mix(self.mix.weight, z, add=x, bias=self.mix.bias)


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
        self.lift = nn.Sequential(Pointwise(3, width * 2), nn.PReLU(width * 2),
                                  Pointwise(width * 2, width))
        self.blocks = nn.Sequential(*[
            SPAFBlock(width, max(1, modes // d), size, share=k < share_first)
            for k, d in enumerate(divisors)])
        self.last = Pointwise(width, width)
        self.pool = nn.AdaptiveAvgPool2d(pool)
        # BatchNorm of the pooled features: they vary by only ~10 % from crop to crop around a
        # large mean, and without it the linear head learns nothing in a CPU-sized budget.
        self.head = nn.Sequential(nn.Flatten(), nn.BatchNorm1d(width * pool * pool),
                                  nn.Linear(width * pool * pool, head_hidden),
                                  nn.PReLU(head_hidden), nn.Linear(head_hidden, 1))
        self._coord_cache = _WeightCache()

    def _coordinate_term(self, x: torch.Tensor) -> torch.Tensor:
        """The coordinate channels' share of the first lift layer, plus its bias (2W, S*S).

        It is the same for every crop; without autograd it is cached while the weights stay the
        same (see :class:`_WeightCache`).
        """
        first = self.lift[0]

        def build() -> torch.Tensor:
            coords = _coords(self.size, x.device, x.dtype).reshape(2, -1)
            return torch.addmm(first.bias[:, None], first.weight[:, 1:], coords)

        return self._coord_cache.get([first.weight, first.bias], build)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != 1 or x.shape[-1] != self.size or x.shape[-2] != self.size:
            raise ValueError(f"expected input (B, 1, {self.size}, {self.size}), got "
                             f"{tuple(x.shape)}")
        b, s = x.shape[0], self.size
        first, act, second = self.lift
        # lift(cat[x, coords]): the crop's column times x plus the fixed coordinate term.
        h = torch.addcmul(self._coordinate_term(x), first.weight[:, :1], x.reshape(b, 1, s * s))
        h = second(act(h).reshape(b, -1, s, s))
        *front, final = self.blocks
        for block in front:
            h = block(h)
        z = final.layers(h)
        # Average pooling commutes with 1x1 convolutions, so last(h + mix(z)) is applied to
        # the 16 x 16 means: the last two full-size passes become passes over 256 pixels.
        u = _mix(final.mix.weight, self._pool(z), add=self._pool(h), bias=final.mix.bias)
        return self.head(self.last(u)).squeeze(1)

    def _pool(self, x: torch.Tensor) -> torch.Tensor:
        # The adaptive pooling is a plain k x k average when the side divides evenly (faster).
        out = self.pool.output_size
        out = out if isinstance(out, int) else out[0]
        if x.shape[-1] % out == 0 and x.shape[-2] == x.shape[-1]:
            k = x.shape[-1] // out
            return nn.functional.avg_pool2d(x, k)
        return self.pool(x)

    def frozen(self) -> "FrozenGedanken":
        """An inference-only copy with the weight-only terms precomputed (see
        :class:`FrozenGedanken`); the network must be in eval mode."""
        return FrozenGedanken(self)

    def reference_forward(self, x: torch.Tensor) -> torch.Tensor:
        """The network as drawn (each module in order, no folding): the definition that
        :meth:`forward` computes faster; kept for tests."""
        coords = _coords(self.size, x.device, x.dtype).expand(x.shape[0], -1, -1, -1)
        h = self.lift(torch.cat([x, coords], dim=1))
        for block in self.blocks:
            z = h
            for layer in block.layers:
                spec = torch.fft.rfft2(z, norm="ortho") * layer.spectral.full_grid_weight()
                y = torch.fft.irfft2(spec, s=z.shape[-2:], norm="ortho")
                z = z + layer.act(y + layer.pointwise(z))
            h = h + block.mix(z)
        return self.head(self.pool(self.last(h))).squeeze(1)


class FrozenGedanken(nn.Module):
    """An inference-only copy of a :class:`GedankenRegressor`, with every term that depends on
    the weights alone computed once, when it is built.

    - the coordinate channels' share of the lift, (2W, S*S);
    - each spectral layer's complex weights on the whole rfft2 grid (C, S, S/2 + 1), so that a
      layer's spectral product is one pass over its spectrum; the 1x1 convolution's bias rides
      on the DC mode (C,);
    - everything after the pooling up to the head's hidden layer -- the last block's 1x1
      convolution and its residual, the last 1x1 convolution, the BatchNorm (its running
      statistics) and the first linear layer -- is one affine map of the pooled features, folded
      in float64: hidden = A pool(z) + B pool(h) + c.

    It computes what ``net.eval()`` computes (a test checks it against
    :meth:`GedankenRegressor.reference_forward`), has no parameters and records no gradients. It
    does not follow later changes of the source's weights: build it again after them
    (:meth:`holopose.models.registry.ZModel.freeze` does so by itself when it sees them).

    Input (B, 1, S, S) standardised crops, output (B,) normalised Z, like the source.
    """

    def __init__(self, net: GedankenRegressor):
        super().__init__()
        if net.head[1].training or not net.head[1].track_running_stats:
            raise ValueError("freeze a GedankenRegressor in eval mode (its BatchNorm must use "
                             "running statistics)")
        self.size, self.width = net.size, net.width
        with torch.no_grad():
            first, act, second = net.lift
            dtype, device = first.weight.dtype, first.weight.device
            coords = _coords(self.size, device, dtype).reshape(2, -1)
            self.coord_term = torch.addmm(first.bias[:, None], first.weight[:, 1:], coords)
            self.lift_x = first.weight[:, :1].clone()
            self.lift_act = act.weight.clone()
            self.lift2_w, self.lift2_b = second.weight.clone(), second.bias.clone()
            self.layers: list[tuple[torch.Tensor, ...]] = []
            for block in net.blocks:
                for layer in block.layers:
                    sp = layer.spectral
                    self.layers.append((sp.full_grid_weight().clone(),
                                        layer.pointwise.bias * math.sqrt(sp.size * sp.size),
                                        layer.pointwise.weight.clone(), layer.act.weight.clone()))
            self.mixes = [(b.mix.weight.clone(), b.mix.bias.clone()) for b in net.blocks]
            self.pool_side = net.pool.output_size if isinstance(net.pool.output_size, int) \
                else net.pool.output_size[0]
            self._fold_tail(net)

    def _fold_tail(self, net: GedankenRegressor) -> None:
        _, bn, lin, hidden_act, out_lin = net.head
        f64 = torch.float64
        w, p = self.width, self.pool_side * self.pool_side
        scale = bn.weight.to(f64) / torch.sqrt(bn.running_var.to(f64) + bn.eps)
        shift = bn.bias.to(f64) - bn.running_mean.to(f64) * scale
        g = (lin.weight.to(f64) * scale).reshape(-1, w, p)          # (hidden, W, P) on last(u)
        last_w, last_b = net.last.weight.to(f64), net.last.bias.to(f64)
        mix_w, mix_b = (t.to(f64) for t in self.mixes[-1])
        on_u = torch.einsum("jcp,cd->jdp", g, last_w)                 # on u = mix(pz) + ph + b
        on_pz = torch.einsum("jdp,de->jep", on_u, mix_w)
        const = (lin.bias.to(f64) + lin.weight.to(f64) @ shift
                 + torch.einsum("jcp,c->j", g, last_b) + torch.einsum("jdp,d->j", on_u, mix_b))
        dtype = lin.weight.dtype
        # (2 W P, hidden): one matrix product takes [pool(z), pool(h)] to the hidden layer
        self.tail_w = torch.cat([on_pz.flatten(1), on_u.flatten(1)], dim=1).T.contiguous() \
            .to(dtype)
        self.tail_b = const.to(dtype)
        self.hidden_act = hidden_act.weight.detach().clone()
        self.out_w = out_lin.weight.detach().T.contiguous().clone()
        self.out_b = out_lin.bias.detach().clone()

    def _apply(self, fn, recurse=True):  # noqa: ANN001 -- nn.Module's signature
        # The folded tensors are plain attributes (not parameters or buffers, so that they
        # never reach a state dict); move them with the module.
        for name, value in list(vars(self).items()):
            if isinstance(value, torch.Tensor):
                setattr(self, name, fn(value))
        self.layers = [tuple(fn(t) for t in layer) for layer in self.layers]
        self.mixes = [tuple(fn(t) for t in mix) for mix in self.mixes]
        return super()._apply(fn, recurse)

    def _spaf(self, z: torch.Tensor, layer: tuple[torch.Tensor, ...]) -> torch.Tensor:
        weight, dc, pointwise, slope = layer
        b, c, h, w = z.shape
        spec = torch.fft.rfft2(z, norm="ortho").mul_(weight)
        spec[..., 0, 0].add_(dc)
        y = torch.fft.irfft2(spec, s=(h, w), norm="ortho")
        if b == 1:  # a plain matrix product accumulates in place; baddbmm_ goes via a copy
            y.view(c, h * w).addmm_(pointwise, z.view(c, h * w))
        else:
            y.view(b, c, h * w).baddbmm_(pointwise.expand(b, -1, -1), z.reshape(b, c, h * w))
        return torch.prelu(y, slope).add_(z)

    def _pool(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[-1] % self.pool_side == 0:
            return nn.functional.avg_pool2d(x, x.shape[-1] // self.pool_side)
        return nn.functional.adaptive_avg_pool2d(x, self.pool_side)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 4 or x.shape[1] != 1 or x.shape[-1] != self.size or x.shape[-2] != self.size:
            raise ValueError(f"expected input (B, 1, {self.size}, {self.size}), got "
                             f"{tuple(x.shape)}")
        with torch.no_grad():
            b, s = x.shape[0], self.size
            h = torch.prelu(torch.addcmul(self.coord_term, self.lift_x, x.reshape(b, 1, s * s)),
                            self.lift_act)
            h = _mix(self.lift2_w, h.reshape(b, -1, s, s), bias=self.lift2_b)
            layers = iter(self.layers)
            for k, (mix_w, mix_b) in enumerate(self.mixes):
                z = self._spaf(self._spaf(h, next(layers)), next(layers))
                if k < len(self.mixes) - 1:
                    h = _mix(mix_w, z, add=h, bias=mix_b)
            pooled = torch.cat([self._pool(z).flatten(1), self._pool(h).flatten(1)], dim=1)
            hidden = torch.prelu(torch.addmm(self.tail_b, pooled, self.tail_w), self.hidden_act)
            return torch.addmm(self.out_b, hidden, self.out_w).squeeze(1)


def parameter_table(model: nn.Module) -> list[tuple[str, int]]:
    """(top-level module name, parameter count) rows, for the README table."""
    # parameters() yields a shared tensor once, so shared spectral weights count once.
    return [(name, sum(p.numel() for p in child.parameters()))
            for name, child in model.named_children()]


def count_parameters(model: nn.Module) -> int:
    """Distinct parameters (shared weights counted once)."""
    return sum(p.numel() for p in model.parameters())



def physics_init(model: GedankenRegressor, *, wavelength_um: float, pixel_um: float,
                 na: float, carrier_cpp: tuple[float, float],
                 z_range_um: tuple[float, float]) -> GedankenRegressor:
    """Physics-informed initial weights for a 1-block-or-more GedankenRegressor (in place).

    The architecture is unchanged; only the starting point differs from a random one:

    - the lift copies the hologram into every channel;
    - in the first SPAF layer of the first block, channel k's spectral weights are the
      side band of the off-axis carrier (a disc of radius NA / lambda around it) times the
      angular-spectrum kernel that refocuses it to plane z_k (z_k evenly spread over
      ``z_range_um``), and its PReLU starts as a ReLU: the layer starts as 12 refocused,
      rectified copies of the object wave, i.e. amplitude images at 12 planes;
    - the second SPAF layer starts as a low-pass filter (local mean of those amplitudes);
    - the block and last 1x1 convolutions start as identities.

    Training then moves every weight freely. It replaces the search for these quadratic-phase
    spectral profiles, which random starts do not find in a CPU-sized budget.
    """
    import numpy as np
    size, width = model.size, model.width
    with torch.no_grad():
        lift1, act, lift2 = model.lift
        lift1.weight.zero_()
        lift1.bias.zero_()
        lift1.weight[:, 0] = 1.0
        act.weight.fill_(1.0)
        eye = torch.eye(width)
        lift2.weight.zero_()
        lift2.bias.zero_()
        lift2.weight[:, :width] = eye
        fy = torch.fft.fftfreq(size, dtype=torch.float64)
        fx = torch.fft.rfftfreq(size, dtype=torch.float64)
        fyy, fxx = torch.meshgrid(fy, fx, indexing="ij")
        radius = na / wavelength_um * pixel_um
        dfx, dfy = fxx - carrier_cpp[0], fyy - carrier_cpp[1]
        inside = (dfx ** 2 + dfy ** 2) <= radius ** 2
        rho2 = (dfx ** 2 + dfy ** 2) / pixel_um ** 2
        kz = torch.sqrt((1 / wavelength_um ** 2 - rho2).clamp_min(0))
        planes = np.linspace(z_range_um[0], z_range_um[1], width)
        for b, block in enumerate(model.blocks):
            first, second = block.layers
            block.mix.weight.copy_(eye)
            block.mix.bias.zero_()
            if b > 0:
                continue
            m = first.spectral.modes
            full = torch.zeros(width, size, m, dtype=torch.complex128)
            for k, z in enumerate(planes):
                kern = torch.polar(inside.double(), 2 * math.pi * z * (kz - 1 / wavelength_um))
                full[k] = kern[:, :m]
            full = full * 2.0
            first.spectral.weight[0] = torch.view_as_real(full[:, :m, :m]).float()
            first.spectral.weight[1] = torch.view_as_real(full[:, size - m:, :m]).float()
            first.pointwise.weight.zero_()
            first.pointwise.bias.zero_()
            first.act.weight.zero_()
            if second.spectral is not first.spectral:
                low = ((fxx ** 2 + fyy ** 2) <= 0.06 ** 2).to(torch.complex128)
                lowk = low[:, :m].unsqueeze(0).repeat(width, 1, 1)
                second.spectral.weight[0] = torch.view_as_real(lowk[:, :m, :m]).float()
                second.spectral.weight[1] = torch.view_as_real(lowk[:, size - m:, :m]).float()
            second.pointwise.weight.zero_()
            second.pointwise.bias.zero_()
            second.act.weight.fill_(1.0)
        model.last.weight.copy_(eye)
        model.last.bias.zero_()
    return model
