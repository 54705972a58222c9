"""Where the field has density: a coarse occupancy grid over the unit cube, refreshed from the field.

The grid marks the cells worth sampling (:mod:`vict.recon.nerf.sampler` spends its samples
there, so empty space is skipped); :func:`visible_cells` bounds it to the cells that some
camera ray crosses, the only ones an image constrains.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import torch

__all__ = ["OccupancyGrid", "visible_cells"]

_DECAY = 0.95
"""Factor of the running max at each update (instant-NGP's): a cell the field has emptied falls below the
threshold after a few updates instead of staying occupied for good."""
_UPDATE_CHUNK = 16384
"""Cell centres per density evaluation of an update (memory only; the result does not depend on it)."""
_VISIBLE_STEPS = 256
"""Points along each ray (between near and far) that mark the cells it crosses: a ray spans at most
sqrt(3) of the unit cube, so at 64 cells per axis that is a point every 0.4 cells, and the dilation
catches a corner cell skipped between two points."""
_VISIBLE_CHUNK = 4096
"""Rays per step of :func:`visible_cells` (memory only)."""


class OccupancyGrid:
    """Coarse boolean grid over the unit cube marking where the field has density.

    instant-NGP style: every few iterations the density at jittered cell centres (a quarter of
    the cells, all of them at the first update after warm-up) updates a decayed running max; a
    cell is occupied where that exceeds ``threshold`` (or the mean, if lower, so the grid never
    empties). Until the first update every cell of ``visible`` is occupied. Cells outside
    ``visible`` (never crossed by a camera ray) stay empty: no image constrains them.
    """

    def __init__(self, *, resolution: int = 64, device=None, visible: "torch.Tensor | None" = None) -> None:
        import torch

        self.resolution = resolution
        self.density = torch.zeros((resolution,) * 3, device=device)
        self.visible = (torch.ones((resolution,) * 3, dtype=torch.bool, device=device) if visible is None
                        else visible.to(device=device, dtype=torch.bool))
        self.occupied = self.visible.clone()
        self.updates = 0

    @property
    def occupied_fraction(self) -> float:
        return float(self.occupied.float().mean())

    def update(self, density_fn, *, generator: "torch.Generator", threshold: float,
               all_cells: bool = False) -> None:
        """Refresh from ``density_fn`` (points [B, 3] -> sigma [B]); ``threshold`` is a density."""
        import torch

        n = self.resolution
        dev = self.density.device
        flat = self.density.view(-1)
        vis = torch.nonzero(self.visible.view(-1))[:, 0]
        if not (all_cells or self.updates == 0):
            vis = vis[torch.randperm(len(vis), generator=generator, device="cpu")[: max(len(vis) // 4, 1)].to(dev)]
        ijk = torch.stack([vis // (n * n), (vis // n) % n, vis % n], -1).float()
        x = (ijk + torch.rand(ijk.shape, generator=generator, device="cpu").to(dev)) / n
        with torch.no_grad():
            sig = torch.cat([density_fn(x[i:i + _UPDATE_CHUNK]) for i in range(0, len(x), _UPDATE_CHUNK)])
        flat.mul_(_DECAY)
        flat[vis] = torch.maximum(flat[vis], sig)
        sel = flat[self.visible.view(-1)]
        thr = min(threshold, float(sel.mean())) if len(sel) else threshold
        self.occupied = (self.density > thr) & self.visible
        self.updates += 1

    def lookup(self, x: "torch.Tensor") -> "torch.Tensor":
        """Occupied flag of points ``x`` [..., 3] in the unit cube (False outside)."""
        n = self.resolution
        ijk = (x * n).long()
        inside = ((ijk >= 0) & (ijk < n)).all(-1)
        ijk = ijk.clamp(0, n - 1)
        return self.occupied[ijk[..., 0], ijk[..., 1], ijk[..., 2]] & inside


def visible_cells(origins: "torch.Tensor", dirs: "torch.Tensor", near: "torch.Tensor", far: "torch.Tensor", *,
                  resolution: int, dilate: int = 1) -> "torch.Tensor":
    """Bool [n, n, n] grid of the cells that rays ``o + t d``, ``near <= t <= far`` cross, dilated by
    ``dilate`` cells (so that the sparse rays given miss no cell between them)."""
    import torch

    n = resolution
    hit = torch.zeros(n ** 3, dtype=torch.bool, device=origins.device)
    s = (torch.arange(_VISIBLE_STEPS, device=origins.device) + 0.5) / _VISIBLE_STEPS
    chunk = _VISIBLE_CHUNK
    for i in range(0, len(origins), chunk):
        t = near[i:i + chunk, None] + (far - near)[i:i + chunk, None] * s
        p = origins[i:i + chunk, None, :] + dirs[i:i + chunk, None, :] * t[..., None]
        ijk = (p * n).long().clamp(0, n - 1).reshape(-1, 3)
        hit[(ijk[:, 0] * n + ijk[:, 1]) * n + ijk[:, 2]] = True
    grid = hit.view(1, 1, n, n, n).float()
    if dilate > 0:
        grid = torch.nn.functional.max_pool3d(grid, 2 * dilate + 1, stride=1, padding=dilate)
    return grid[0, 0] > 0
