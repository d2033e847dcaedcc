"""Focus criteria on refocus stacks. Each takes a complex stack (B, H, W) and returns (B,)
float64 scores, larger = sharper, unless its docstring says otherwise."""
from __future__ import annotations

from typing import Callable

import torch

__all__ = ["CRITERIA", "normalized_variance", "tamura", "gradient_tamura", "gradient_gini",
           "tenenbaum", "integrated_amplitude", "binary_coherence",
           "binary_coherence_clipped"]


def _flat(x: torch.Tensor) -> torch.Tensor:
    return x.reshape(x.shape[0], -1).double()


def normalized_variance(stack: torch.Tensor) -> torch.Tensor:
    """var(|u|^2) / mean(|u|^2) (Fonseca et al. 2016's normalized variance, on intensity)."""
    i = _flat(stack.abs() ** 2)
    return i.var(dim=1) / i.mean(dim=1)


def tamura(stack: torch.Tensor) -> torch.Tensor:
    """Tamura coefficient sqrt(std / mean) of the amplitude."""
    a = _flat(stack.abs())
    return torch.sqrt(a.std(dim=1) / a.mean(dim=1))


def _gradient_modulus(stack: torch.Tensor) -> torch.Tensor:
    gx = stack[..., :, 1:] - stack[..., :, :-1]
    gy = stack[..., 1:, :] - stack[..., :-1, :]
    return torch.sqrt(gx[..., :-1, :].abs() ** 2 + gy[..., :, :-1].abs() ** 2)


def gradient_tamura(stack: torch.Tensor) -> torch.Tensor:
    """Tamura coefficient of the complex gradient modulus |grad u| (Tamamitsu et al.)."""
    g = _flat(_gradient_modulus(stack))
    return torch.sqrt(g.std(dim=1) / g.mean(dim=1))


def gradient_gini(stack: torch.Tensor) -> torch.Tensor:
    """Gini index of the complex gradient modulus |grad u| (a sparsity measure)."""
    g, _ = torch.sort(_flat(_gradient_modulus(stack)), dim=1)
    n = g.shape[1]
    k = torch.arange(1, n + 1, dtype=torch.float64, device=g.device)
    total = g.sum(dim=1, keepdim=True)
    return 1 - 2 * ((g / total) * ((n - k + 0.5) / n)).sum(dim=1)


def tenenbaum(stack: torch.Tensor) -> torch.Tensor:
    """Tenenbaum gradient: mean squared Sobel gradient of the amplitude."""
    a = stack.abs().double().unsqueeze(1)
    kx = torch.tensor([[-1, 0, 1], [-2, 0, 2], [-1, 0, 1]], dtype=torch.float64,
                      device=a.device).reshape(1, 1, 3, 3)
    gx = torch.nn.functional.conv2d(a, kx)
    gy = torch.nn.functional.conv2d(a, kx.transpose(-1, -2))
    return _flat(gx ** 2 + gy ** 2).mean(dim=1)


def integrated_amplitude(stack: torch.Tensor) -> torch.Tensor:
    """Mean amplitude (Dubois et al. 2006): minimal at focus for amplitude objects, maximal for
    pure phase objects. Returned as is: the search decides the direction."""
    return _flat(stack.abs()).mean(dim=1)


def binary_coherence(stack: torch.Tensor, clip_quantile: float | None = None) -> torch.Tensor:
    """|sum a^2| / sum |a|^2 of the AC field a = u - mean(u): holopose's own criterion.

    The megarena target is a two-level object: r = 1 + kappa D with kappa a complex constant and
    D the real 0..1 dot map. In focus (a pupil-limited D stays real), the AC field is therefore
    a real map times one constant phase, and the ratio is 1. Defocus gives each spatial
    frequency its own phase, so the ratio falls -- quadratically near focus and for every
    structure, not only for the sharp edges amplitude criteria need. A Talbot self-image
    re-phases only the periodic part of the pattern; the code's missing lines stay dephased, so
    the true focus keeps the highest score. It needs no choice of amplitude or phase contrast.

    ``clip_quantile``: cap each plane's |a| at that quantile of its own |a| (0.9 in
    :func:`binary_coherence_clipped`). The ratio weighs pixels by |a|^2, so an object of
    another contrast phase than the dots (dust, a defect: an opaque particle on relief dots has
    14 times a 0.87-amplitude dot's |a|^2) pulls the focus towards its own; capped, it counts as
    much as the frame's strongest dot edges. In focus the capped field is still one real map
    times one phase, so the ratio's maximum stays at the focus of a two-level target.
    """
    # The illumination envelope adds a slow real map with the background's phase, not the
    # dots'; subtracting a local mean over k pixels (several pattern periods) removes it.
    a = stack.to(torch.complex128)
    k = max(3, min(41, (min(a.shape[-2:]) // 8) | 1))
    a = (a[..., k // 2:a.shape[-2] - k // 2, k // 2:a.shape[-1] - k // 2] - _box_mean(a, k))
    a = a.reshape(a.shape[0], -1)
    if clip_quantile is not None:
        if not 0.0 < clip_quantile <= 1.0:
            raise ValueError(f"clip_quantile must be in (0, 1], got {clip_quantile}")
        mag = a.abs()
        rank = max(1, min(mag.shape[1], int(round(clip_quantile * mag.shape[1]))))
        cap = torch.kthvalue(mag, rank, dim=1).values[:, None]
        a = a * torch.clamp(cap / mag.clamp_min(torch.finfo(mag.dtype).tiny), max=1.0)
    return (a * a).sum(dim=1).abs() / (a.abs() ** 2).sum(dim=1)


def binary_coherence_clipped(stack: torch.Tensor) -> torch.Tensor:
    """:func:`binary_coherence` with each plane's |a| capped at its 90th percentile: robust to
    dust and defects. A plane costs about 1.4 times the plain criterion's (a full 142-plane
    sweep with it: 3.9 s against 2.7 s on the 2-core CPU), which is why
    :func:`holopose.focus.search.autofocus` uses it only to refine the binary-coherence focus
    (no measurable change in the search's time)."""
    return binary_coherence(stack, clip_quantile=0.9)


def _box_mean(x: torch.Tensor, k: int) -> torch.Tensor:
    """Mean over k x k windows (valid positions only), by cumulative sums: O(1) per pixel."""
    def along(y: torch.Tensor, dim: int) -> torch.Tensor:
        c = torch.cumsum(y, dim=dim)
        zero = torch.zeros_like(c.narrow(dim, 0, 1))
        c = torch.cat([zero, c], dim=dim)
        n = c.shape[dim]
        return (c.narrow(dim, k, n - k) - c.narrow(dim, 0, n - k)) / k
    return along(along(x, -1), -2)


CRITERIA: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {
    "binary-coherence": binary_coherence,
    "binary-coherence-clipped": binary_coherence_clipped,
    "normalized-variance": normalized_variance,
    "tamura": tamura,
    "gradient-tamura": gradient_tamura,
    "gradient-gini": gradient_gini,
    "tenenbaum": tenenbaum,
    "integrated-amplitude": integrated_amplitude,
}
