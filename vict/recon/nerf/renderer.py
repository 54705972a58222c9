"""Volume rendering: rays through the field to colour, depth and opacity.

Rendering is the discrete volume rendering of Mildenhall et al. (NeRF, ECCV 2020):

    C = sum_k T_k (1 - exp(-sigma_k delta_k)) c_k,   T_k = exp(-sum_{j<k} sigma_j delta_j),

with the samples t_k and their interval lengths delta_k from :mod:`vict.recon.nerf.sampler`
and, where given, the tip light and the frame's gain of :mod:`vict.recon.nerf.lighting`. A ray's
depth is its expected distance sum_k w_k t_k / sum_k w_k or its weight median, the distance
where the accumulated weight reaches half the opacity sum_k w_k.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from vict.recon.nerf.sampler import CANDIDATE_BINS, sample_along

if TYPE_CHECKING:
    import torch

    from vict.recon.nerf.field import NerfField
    from vict.recon.nerf.lighting import TipLight
    from vict.recon.nerf.occupancy import OccupancyGrid

__all__ = ["RenderOutput", "volume_weights", "composite", "render_rays", "render_image"]


@dataclass
class RenderOutput:
    """What :func:`render_rays` returns, per ray unless noted."""

    rgb: "torch.Tensor"
    """[R, 3] composited colour (background black)."""
    depth: "torch.Tensor"
    """[R] expected distance along the ray, sum_k w_k t_k / sum_k w_k (cube units)."""
    depth_median: "torch.Tensor"
    """[R] distance where the accumulated weight reaches half the opacity."""
    weights: "torch.Tensor"
    """[R, K] w_k = T_k (1 - exp(-sigma_k delta_k))."""
    t: "torch.Tensor"
    """[R, K] sample distances."""
    opacity: "torch.Tensor"
    """[R] sum_k w_k."""


def volume_weights(sigma: "torch.Tensor", delta: "torch.Tensor") -> tuple["torch.Tensor", "torch.Tensor"]:
    """Weights ``w_k = T_k (1 - exp(-sigma_k delta_k))`` and transmittance ``T_k = exp(-sum_{j<k} sigma_j delta_j)``.

    ``sigma`` and ``delta`` are [R, K], samples ordered along each ray.
    """
    import torch

    tau = sigma * delta
    trans = torch.exp(-torch.cumsum(torch.cat([torch.zeros_like(tau[:, :1]), tau[:, :-1]], 1), 1))
    return trans * (1.0 - torch.exp(-tau)), trans


def composite(weights: "torch.Tensor", rgb: "torch.Tensor", t: "torch.Tensor", light: TipLight | None,
              gain: "torch.Tensor | None") -> "torch.Tensor":
    """sum_k w_k L(t_k) c_k, times the ray's gain: [R, K], [R, K, 3], [R, K] -> [R, 3]."""
    w = weights if light is None else weights * light.factor(t)
    out = (w[..., None] * rgb).sum(1)
    return out if gain is None else out * gain[:, None]


def render_rays(field: "NerfField", origins: "torch.Tensor", dirs: "torch.Tensor", near: "torch.Tensor",
                far: "torch.Tensor", *, n_samples: int = 48, occupancy: OccupancyGrid | None = None,
                light: TipLight | None = None, gain: "torch.Tensor | None" = None) -> RenderOutput:
    """Volume-render rays ``o + t d`` (cube units, unit ``d``) between ``near`` and ``far`` [R].

    Returns colour, expected and weight-median depth along the ray, weights, samples and opacity.
    Sampling is deterministic (each sample at its stratum's middle): training draws its own jitter
    (:mod:`vict.recon.nerf.trainer`). ``light`` lights each sample at its distance from the ray's
    origin (the camera), ``gain`` [R] scales each ray's colour (the frame's exposure).
    """
    import torch

    t, delta = sample_along(origins, dirs, near, far, n_samples, occupancy, None, False, CANDIDATE_BINS)
    r, k = t.shape
    pts = (origins[:, None, :] + dirs[:, None, :] * t[..., None]).reshape(-1, 3)
    sigma, rgb = field(pts, dirs[:, None, :].expand(r, k, 3).reshape(-1, 3))
    weights, _ = volume_weights(sigma.view(r, k), delta)
    opacity = weights.sum(1)
    rgb_out = composite(weights, rgb.view(r, k, 3), t, light, gain)
    depth = (weights * t).sum(1) / opacity.clamp(min=1e-6)
    cum = torch.cumsum(weights, 1)
    med_idx = torch.searchsorted(cum.detach(), (0.5 * opacity.detach())[:, None].contiguous()).clamp(max=k - 1)
    depth_median = torch.gather(t, 1, med_idx)[:, 0]
    return RenderOutput(rgb=rgb_out, depth=depth, depth_median=depth_median, weights=weights, t=t,
                        opacity=opacity)


def render_image(field_: "NerfField", rays: dict, *, n_samples: int, occupancy: OccupancyGrid | None,
                 chunk_points: int = 16384, light: TipLight | None = None) -> dict[str, np.ndarray]:
    """Render flattened rays (a :func:`~vict.recon.nerf.rays.pixel_rays` dict of arrays) -> rgb [R, 3], z-depth and
    weight-median z-depth [R] in world units, opacity [R], and ``spread`` [R]: the distance between
    the first and third quartiles of the ray's weights over the median distance (a sharp surface
    gives nearly 0, a fog of low density that colour alone placed gives large values).

    Rays go through the field in chunks of about ``chunk_points`` samples: the encoding's
    intermediates then stay in the CPU caches (several times faster than one big batch).
    An optional ``"gain"`` entry [R] of ``rays`` scales each ray's colour; ``light`` as in :func:`render_rays`.
    """
    import torch

    dev = next(field_.parameters()).device
    out = {"rgb": [], "depth": [], "depth_median": [], "opacity": [], "spread": []}
    tens = {k: torch.as_tensor(np.ascontiguousarray(v)).to(dev) for k, v in rays.items()}
    chunk = max(1, chunk_points // n_samples)
    with torch.inference_mode():
        for i in range(0, tens["dirs"].shape[0], chunk):
            sl = slice(i, i + chunk)
            ro = render_rays(field_, tens["origins"][sl], tens["dirs"][sl], tens["near"][sl], tens["far"][sl],
                             n_samples=n_samples, occupancy=occupancy, light=light,
                             gain=tens["gain"][sl] if "gain" in tens else None)
            zt = tens["z_per_t"][sl]
            out["rgb"].append(ro.rgb.cpu())
            out["depth"].append((ro.depth * zt).cpu())
            out["depth_median"].append((ro.depth_median * zt).cpu())
            out["opacity"].append(ro.opacity.cpu())
            cum = torch.cumsum(ro.weights, 1)
            k = ro.t.shape[1]
            q = torch.searchsorted(cum, ro.opacity[:, None] * torch.tensor([0.25, 0.75], device=dev)[None]
                                   ).clamp(max=k - 1)
            tq = torch.gather(ro.t, 1, q)
            out["spread"].append(((tq[:, 1] - tq[:, 0]) / ro.depth_median.clamp(min=1e-9)).cpu())
    return {k: torch.cat(v).numpy() for k, v in out.items()}
