"""The radiance field F(x, d) -> (sigma, c).

A density MLP maps the position code (:mod:`vict.recon.nerf.encodings`) to log-density and
geometry features, a colour MLP maps those features and the direction code to RGB.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

from vict.recon.nerf.base import module_base
from vict.recon.nerf.encodings import FrequencyEncoding, HashEncoding, sh_encoding

if TYPE_CHECKING:
    import torch

__all__ = ["NerfField"]

_GEO_FEATURES = 15
"""Geometry features from the density MLP to the colour MLP (instant-NGP's: with the log-density, a
16-wide output)."""
_OCTAVES = 10
"""Octaves of the frequency encoding (the ``"frequency"`` baseline): NeRF's L = 10 for positions."""


def _mlp(n_in: int, hidden: int, n_out: int, layers: int):
    import torch

    mods, d = [], n_in
    for _ in range(layers):
        mods += [torch.nn.Linear(d, hidden), torch.nn.ReLU()]
        d = hidden
    mods.append(torch.nn.Linear(d, n_out))
    return torch.nn.Sequential(*mods)


class NerfField(module_base()):
    """F(x, d) -> (sigma, rgb): position encoding -> density MLP -> (log sigma, geometry features);
    features + SH(d) -> colour MLP -> sigmoid RGB. Density is a truncated exponential
    ``exp(clamp(s, max=11))`` (instant-NGP's activation; the clamp keeps it finite).

    Parameters
    ----------
    encoding
        ``"hash"`` (:class:`HashEncoding`) or ``"frequency"`` (:class:`FrequencyEncoding`, the baseline).
    levels, log2_table_size, features, max_resolution
        Hash-grid settings (the frequency encoding has ``_OCTAVES`` octaves).
    hidden, layers
        Width and number of hidden layers of the density MLP; the colour MLP has one layer more.
        It takes ``_GEO_FEATURES`` geometry features from the density MLP.
    sh_degree
        Bands of the direction encoding.
    """

    def __init__(self, *, encoding: Literal["hash", "frequency"] = "hash", levels: int = 16,
                 log2_table_size: int = 15, features: int = 2, max_resolution: int = 512,
                 hidden: int = 24, layers: int = 1, sh_degree: int = 4) -> None:
        super().__init__()
        if encoding == "hash":
            self.encoder = HashEncoding(levels=levels, log2_table_size=log2_table_size, features=features,
                                        max_resolution=max_resolution)
        elif encoding == "frequency":
            self.encoder = FrequencyEncoding(octaves=_OCTAVES)
        else:
            raise ValueError(f"encoding must be 'hash' or 'frequency', got {encoding!r}")
        self.sh_degree = sh_degree
        self.density_mlp = _mlp(self.encoder.out_dim, hidden, 1 + _GEO_FEATURES, layers)
        self.color_mlp = _mlp(_GEO_FEATURES + sh_degree ** 2, hidden, 3, layers + 1)

    def density(self, x: "torch.Tensor") -> "torch.Tensor":
        """sigma [B] at points ``x`` [B, 3] in the unit cube."""
        import torch

        return torch.exp(self.density_mlp(self.encoder(x))[:, 0].clamp(max=11.0))

    def forward(self, x: "torch.Tensor", d: "torch.Tensor") -> tuple["torch.Tensor", "torch.Tensor"]:
        """sigma [B] and rgb [B, 3] at points ``x`` [B, 3] seen along unit directions ``d`` [B, 3]."""
        import torch

        h = self.density_mlp(self.encoder(x))
        sigma = torch.exp(h[:, 0].clamp(max=11.0))
        rgb = torch.sigmoid(self.color_mlp(torch.cat([h[:, 1:], sh_encoding(d, self.sh_degree)], -1)))
        return sigma, rgb
