"""Baselines of the earlier FEMTO-ST work: a MobileNetV3-style CNN and the tiny ViT (TViT)."""
from __future__ import annotations

import torch
from torch import nn

__all__ = ["MobileNetRegressor", "TinyViTRegressor"]


class _SqueezeExcite(nn.Module):
    def __init__(self, channels: int, reduced: int):
        super().__init__()
        self.fc = nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Conv2d(channels, reduced, 1),
                                nn.ReLU(inplace=True), nn.Conv2d(reduced, channels, 1),
                                nn.Hardsigmoid(inplace=True))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.fc(x)


class _InvertedResidual(nn.Module):
    def __init__(self, cin: int, expand: int, cout: int, kernel: int, stride: int, se: bool,
                 act: type[nn.Module]):
        super().__init__()
        layers: list[nn.Module] = []
        if expand != cin:
            layers += [nn.Conv2d(cin, expand, 1, bias=False), nn.BatchNorm2d(expand), act()]
        layers += [nn.Conv2d(expand, expand, kernel, stride, kernel // 2, groups=expand,
                             bias=False), nn.BatchNorm2d(expand), act()]
        if se:
            layers.append(_SqueezeExcite(expand, max(8, expand // 4)))
        layers += [nn.Conv2d(expand, cout, 1, bias=False), nn.BatchNorm2d(cout)]
        self.body = nn.Sequential(*layers)
        self.residual = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.body(x)
        return x + y if self.residual else y


class MobileNetRegressor(nn.Module):
    """A MobileNetV3-Small-style regressor: (B, 1, S, S) -> (B,). About 0.9 M parameters."""

    # (kernel, expansion, out, squeeze-excite, hard-swish, stride), after MobileNetV3-Small.
    _CFG = [(3, 16, 16, True, False, 2), (3, 72, 24, False, False, 2),
            (3, 88, 24, False, False, 1), (5, 96, 40, True, True, 2),
            (5, 240, 40, True, True, 1), (5, 240, 40, True, True, 1),
            (5, 120, 48, True, True, 1), (5, 144, 48, True, True, 1),
            (5, 288, 96, True, True, 2), (5, 576, 96, True, True, 1),
            (5, 576, 96, True, True, 1)]

    def __init__(self, *, size: int = 128):
        super().__init__()
        self.size = size
        layers: list[nn.Module] = [nn.Conv2d(1, 16, 3, 2, 1, bias=False), nn.BatchNorm2d(16),
                                   nn.Hardswish()]
        cin = 16
        for k, e, c, se, hs, s in self._CFG:
            layers.append(_InvertedResidual(cin, e, c, k, s, se,
                                            nn.Hardswish if hs else nn.ReLU))
            cin = c
        layers += [nn.Conv2d(cin, 576, 1, bias=False), nn.BatchNorm2d(576), nn.Hardswish(),
                   nn.AdaptiveAvgPool2d(1), nn.Flatten()]
        self.features = nn.Sequential(*layers)
        self.head = nn.Sequential(nn.Linear(576, 256), nn.Hardswish(), nn.Linear(256, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(x)).squeeze(1)


class TinyViTRegressor(nn.Module):
    """The tiny ViT of Cuenat et al. 2022: patch 16, 12 layers, 8 heads, hidden 128, MLP 1024
    (about 4 M parameters), with a class token and a linear regression head."""

    def __init__(self, *, size: int = 128, patch: int = 16, depth: int = 12, heads: int = 8,
                 hidden: int = 128, mlp: int = 1024):
        super().__init__()
        if size % patch:
            raise ValueError(f"size {size} must be a multiple of the patch {patch}")
        self.size = size
        self.embed = nn.Conv2d(1, hidden, patch, patch)
        n = (size // patch) ** 2
        self.cls = nn.Parameter(torch.zeros(1, 1, hidden))
        self.pos = nn.Parameter(0.02 * torch.randn(1, n + 1, hidden))
        layer = nn.TransformerEncoderLayer(hidden, heads, mlp, dropout=0.0, activation="gelu",
                                           batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, depth, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(hidden)
        self.head = nn.Linear(hidden, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        tokens = self.embed(x).flatten(2).transpose(1, 2)
        tokens = torch.cat([self.cls.expand(x.shape[0], -1, -1), tokens], dim=1) + self.pos
        return self.head(self.norm(self.encoder(tokens)[:, 0])).squeeze(1)
