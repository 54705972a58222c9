"""Where the samples along a ray go: stratified inverse-CDF sampling guided by the occupancy grid.

Sampling (coarse to fine) uses an occupancy grid (:class:`~vict.recon.nerf.occupancy.OccupancyGrid`):
a coarse boolean grid over the unit cube, refreshed from the field during training, defines a
piecewise-constant density of samples along each ray; ``n_samples`` points are drawn from it by
stratified inverse-CDF sampling, so a fixed number of field evaluations lands in occupied space
(empty space is skipped) and every tensor keeps a fixed shape (friendly to ``torch.compile``).
Each sample's interval length is the occupied length it stands for, ``delta_k = 1 / (K p(t_k))``,
i.e. uniform steps through occupied space, as ray marching with empty-space skipping takes them.
Occupied cells are treated as semi-opaque when building that density (transmittance 1/e per 12
cells), so samples favour the first occupied stretch of a ray over never-seen space behind a wall,
and a tenth of each ray's samples spread uniformly over [near, far], so that a surface behind an
early fog is still found.

Both used to be much tighter (1/e per 3 cells, 0.1% uniform), and that starved the far walls: the
samples gathered in the first cells any fog had marked occupied, the field could put density
nowhere else, and the fog became the surface. On a realistic synthetic video with COLMAP's poses
(``/work`` experiment, ethmoid R, 70 frames) the depth came out compressed, -17% at 5-10 mm true
depth and -55% at 20-30 mm, median error 5.31 mm (p90 20.6 mm, signed -5.31 mm), held-out PSNR
21.1 dB, 26% of the pixels valid. At 12 cells and 10%: 1.68 mm (p90 6.76, signed -0.40), 25.2 dB,
44% valid; 12 cells alone, 25% uniform alone and no semi-opacity at all gave 1.70-1.79 mm.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import torch

    from vict.recon.nerf.occupancy import OccupancyGrid

__all__ = ["sample_along", "sample_with_jitter", "CANDIDATE_BINS"]

CANDIDATE_BINS = 128
"""Bins of each ray's piecewise-constant sample density, in training and rendering alike. A ray crosses
64 to 111 cells of the study's 64^3 occupancy grid (along an axis to along the diagonal), so a cell gets
one or two bins (the tiny preset's 32^3 grid, two to four): enough to tell an occupied cell from its
empty neighbour, and more bins lengthen every ray's cumulative sum without reaching other cells."""

_OCC_DEPTH_CELLS = 12.0
"""Occupied cells over which the sample density falls by 1/e along a ray (module docstring)."""
_UNIFORM_SHARE = 0.1
"""Share of each ray's samples spread uniformly over [near, far], so that no stretch goes unseen."""


def sample_along(origins: "torch.Tensor", dirs: "torch.Tensor", near: "torch.Tensor", far: "torch.Tensor",
                 n_samples: int, occupancy: OccupancyGrid | None, generator: "torch.Generator | None",
                 perturb: bool, n_candidates: int) -> tuple["torch.Tensor", "torch.Tensor"]:
    """Stratified inverse-CDF samples t [R, K] and their interval lengths delta [R, K].

    ``perturb`` jitters each sample within its stratum (drawn from ``generator``); off, each sits at its
    stratum's middle and sampling is deterministic.
    """
    import torch

    r = origins.shape[0]
    if perturb:
        jitter = torch.rand(r, n_samples, generator=generator).to(origins.device)
    else:
        jitter = torch.full((r, n_samples), 0.5, device=origins.device)
    return sample_with_jitter(origins, dirs, near, far, n_samples, occupancy, jitter, n_candidates)


def sample_with_jitter(origins: "torch.Tensor", dirs: "torch.Tensor", near: "torch.Tensor", far: "torch.Tensor",
                       n_samples: int, occupancy: OccupancyGrid | None, jitter: "torch.Tensor",
                       n_candidates: int = CANDIDATE_BINS) -> tuple["torch.Tensor", "torch.Tensor"]:
    """:func:`sample_along` with the strata jitter [R, K] in [0, 1) given (so the caller owns the random stream).

    Rays ``o + t d`` between ``near`` and ``far`` [R] are cut into ``n_candidates`` bins; without an
    occupancy grid every bin is equally likely (uniform stratified sampling).
    """
    import torch

    r = origins.shape[0]
    edges = torch.linspace(0.0, 1.0, n_candidates + 1, device=origins.device)
    span = (far - near)[:, None]
    t_edges = near[:, None] + span * edges
    if occupancy is None:
        pdf = torch.ones(r, n_candidates, device=origins.device)
    else:
        mid = 0.5 * (t_edges[:, 1:] + t_edges[:, :-1])
        occ = occupancy.lookup(origins[:, None, :] + dirs[:, None, :] * mid[..., None]).float()
        # Treat occupied space as semi-opaque (transmittance 1/e per `_OCC_DEPTH_CELLS` cells), so
        # samples favour the first occupied stretch over unseen space behind a wall.
        occ_len = torch.cumsum(occ, 1) * (span / n_candidates) - occ * (span / n_candidates)
        pdf = occ * torch.exp(-occ_len * occupancy.resolution / _OCC_DEPTH_CELLS)
        pdf = pdf / pdf.sum(1, keepdim=True).clamp(min=1e-12)
        pdf = (1.0 - _UNIFORM_SHARE) * pdf + _UNIFORM_SHARE / n_candidates
    pdf = pdf / pdf.sum(1, keepdim=True)
    cdf = torch.cat([torch.zeros_like(pdf[:, :1]), torch.cumsum(pdf, 1)], 1)
    cdf[:, -1] = 1.0
    u = ((torch.arange(n_samples, device=origins.device) + jitter) / n_samples).contiguous()
    bin_idx = torch.searchsorted(cdf, u, right=True).clamp(1, n_candidates) - 1
    c0 = torch.gather(cdf, 1, bin_idx)
    p = torch.gather(pdf, 1, bin_idx)
    bin_w = span / n_candidates
    t = torch.gather(t_edges, 1, bin_idx) + ((u - c0) / p).clamp(0.0, 1.0) * bin_w
    return t, bin_w / (n_samples * p)
