"""Training: fit the field (and the frames' exposure) to a set of rays, and the PSNR that scores it.

The loss is the colour MSE plus the optional depth, sparse-depth and opacity terms of
:func:`train_field`; each step renders a batch of rays as :mod:`vict.recon.nerf.renderer` does,
with the strata jitter drawn from the caller's generator so that the same seed gives the same field.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from vict.errors import VictError
from vict.recon.nerf.renderer import composite, volume_weights
from vict.recon.nerf.sampler import sample_with_jitter

if TYPE_CHECKING:
    import torch

    from vict.recon.nerf.field import NerfField
    from vict.recon.nerf.lighting import Exposure, TipLight, Vignetting
    from vict.recon.nerf.occupancy import OccupancyGrid
    from vict.recon.nerf.poses import PoseCorrection
    from vict.recon.nerf.rays import RayBatch

__all__ = ["TrainResult", "train_field", "psnr"]

log = logging.getLogger(__name__)


def psnr(pred: np.ndarray, target: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Peak signal-to-noise ratio (dB) of images in [0, 1], over ``mask`` pixels if given."""
    err = (np.asarray(pred, np.float64) - np.asarray(target, np.float64)) ** 2
    if mask is not None:
        err = err[np.asarray(mask, bool)]
    mse = float(err.mean())
    return float("inf") if mse == 0 else -10.0 * math.log10(mse)


@dataclass
class TrainResult:
    """Log of one :func:`train_field` call."""

    iterations: int
    seconds: float
    loss: list[float] = field(default_factory=list)
    """Loss every ``log_every`` iterations."""
    train_psnr: float = float("nan")
    """PSNR of the colour term over the last ``log_every`` iterations."""
    optimizer: object = None
    """The Adam optimiser, to continue training in the next round."""


def train_field(field_: "NerfField", rays: RayBatch, *, iterations: int, batch_rays: int, n_samples: int,
                lr: float, lambda_d: float, occupancy: OccupancyGrid | None, generator: "torch.Generator",
                lambda_sparse: float = 0.0, optimizer=None, start_iteration: int = 0, occ_every: int = 16,
                occ_warmup: int = 256,
                log_every: int = 100, light: TipLight | None = None, exposure: "Exposure | None" = None,
                lambda_opaque: float = 0.0, poses: "PoseCorrection | None" = None, pose_lr: float = 1e-3,
                pose_start: int = 0, lr_final_fraction: float = 1.0,
                vignetting: "Vignetting | None" = None) -> TrainResult:
    """Optimise ``field_`` on ``rays`` with L = MSE(rgb) + lambda_d L_depth + lambda_sparse L_sparse.

    The depth term is the mean of |z - z*| / z* over rays with a finite target z* (stereo depth),
    a relative error so that its weight does not depend on the SfM's arbitrary unit. The sparse
    term (rays through the SfM's sparse points, ``rays.sparse_depth``) asks more of the ray, as
    DS-NeRF does: its weights must lie at the point's depth, sum_k w_k |z_k - z*| / z* over
    sum_k w_k, and the ray must be opaque there, + (1 - sum_k w_k); the expected depth alone can be
    right with a floater in front of the surface and mass behind it. Adam with
    instant-NGP's betas (0.9, 0.99) and eps 1e-15; ``optimizer`` continues a previous one (rounds).
    ``light`` and ``exposure`` (with ``rays.frame``) model the tip light and each frame's gain;
    the exposure's gains are optimised with the field, and so is ``vignetting``, the image's radial gain
    (from ``rays.z_per_t``). ``lambda_opaque`` weighs + mean(1 - sum_k w_k)
    over the masked rays: in a closed cavity every pixel sees tissue, so a dark pixel is a far or
    dim wall, not empty space in front of a black background. ``poses`` (with ``rays.frame``) corrects
    every ray's camera from iteration ``pose_start`` on (counted as ``start_iteration`` is), at its own
    learning rate ``pose_lr`` (:mod:`vict.recon.nerf.poses`). ``lr_final_fraction`` < 1 decays every learning
    rate exponentially over this call's iterations, from its base to that fraction of it; each call (a
    round) starts again from the base, so a round ends on a settled field.

    Raises
    ------
    VictError
        When the loss becomes NaN (training diverged).
    """
    import torch

    dev = rays.origins.device
    params = list(field_.parameters()) + [p for m in (exposure, vignetting) if m is not None for p in m.parameters()]
    if (exposure is not None or poses is not None) and rays.frame is None:
        raise ValueError("an Exposure or PoseCorrection needs rays.frame (the frame index of every ray)")
    if optimizer is None:
        groups = [{"params": params}]
        if poses is not None:
            groups.append({"params": list(poses.parameters()), "lr": pose_lr})
        optimizer = torch.optim.Adam(groups, lr=lr, betas=(0.9, 0.99), eps=1e-15, fused=True)
    if not 0.0 < lr_final_fraction <= 1.0:
        raise ValueError(f"lr_final_fraction must be in (0, 1], got {lr_final_fraction}")
    bases = [g.setdefault("base_lr", g["lr"]) for g in optimizer.param_groups]  # kept across rounds
    n_rays = rays.origins.shape[0]
    has_depth = rays.depth is not None and lambda_d > 0
    has_sparse = rays.sparse_depth is not None and lambda_sparse > 0
    step = _make_step(field_, n_samples, light, lambda_opaque)
    result = TrainResult(iterations=0, seconds=0.0)
    start = time.perf_counter()
    mse_acc, n_acc = 0.0, 0
    for it in range(start_iteration, start_iteration + iterations):
        if lr_final_fraction < 1.0:
            f = lr_final_fraction ** ((it - start_iteration) / max(iterations - 1, 1))
            for g, base in zip(optimizer.param_groups, bases):
                g["lr"] = base * f
        if occupancy is not None and it >= occ_warmup and it % occ_every == 0:
            # Empty where crossing a whole cell would absorb under 1% of the light:
            # 1 - exp(-sigma / n) < 0.01.
            occupancy.update(field_.density, generator=generator,
                             threshold=-math.log(0.99) * occupancy.resolution)
        idx = torch.randint(0, n_rays, (batch_rays,), generator=generator).to(dev)
        jitter = torch.rand(batch_rays, n_samples, generator=generator).to(dev)
        target_d = rays.depth[idx] if has_depth else None
        target_s = rays.sparse_depth[idx] if has_sparse else None
        gain = exposure(rays.frame[idx]) if exposure is not None else None
        if vignetting is not None:
            v = vignetting(rays.z_per_t[idx])
            gain = v if gain is None else gain * v
        origins, dirs = rays.origins[idx], rays.dirs[idx]
        if poses is not None and it >= pose_start:
            origins, dirs = poses(rays.frame[idx], origins, dirs)
        loss, mse = step(origins, dirs, rays.near[idx], rays.far[idx], rays.z_per_t[idx],
                         rays.rgb[idx], rays.mask[idx], target_d, jitter, occupancy,
                         lambda_d if has_depth else 0.0, target_s, lambda_sparse if has_sparse else 0.0, gain)
        lv = float(loss.detach())
        if not math.isfinite(lv):
            raise VictError(f"NeRF training diverged at iteration {it} (loss {lv}); lower the learning rate "
                            f"(NerfConfig.lr, now {lr:g}) or lambda_d ({lambda_d:g}), or check the input frames")
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        mse_acc += float(mse)
        n_acc += 1
        if (it + 1) % log_every == 0:
            result.loss.append(lv)
            result.train_psnr = -10.0 * math.log10(max(mse_acc / n_acc, 1e-12))
            log.info("iteration %d: loss %.5f, train PSNR %.2f dB, occupied %.3f", it + 1, lv, result.train_psnr,
                     occupancy.occupied_fraction if occupancy is not None else 1.0)
            mse_acc, n_acc = 0.0, 0
        result.iterations += 1
    if n_acc:
        result.train_psnr = -10.0 * math.log10(max(mse_acc / n_acc, 1e-12))
    result.seconds = time.perf_counter() - start
    result.optimizer = optimizer
    return result


def _make_step(field_: "NerfField", n_samples: int, light: TipLight | None, lambda_opaque: float):
    """The differentiable part of one iteration: render a batch and return (loss, colour MSE)."""
    import torch

    def step(origins, dirs, near, far, z_per_t, rgb, mask, target_d, jitter, occupancy, lambda_d,
             target_s, lambda_s, gain):
        t, delta = sample_with_jitter(origins, dirs, near, far, n_samples, occupancy, jitter)
        r, k = t.shape
        pts = (origins[:, None, :] + dirs[:, None, :] * t[..., None]).reshape(-1, 3)
        sigma, col = field_(pts, dirs[:, None, :].expand(r, k, 3).reshape(-1, 3))
        weights, _ = volume_weights(sigma.view(r, k), delta)
        pred = composite(weights, col.view(r, k, 3), t, light, gain)
        m = mask.to(pred.dtype)
        mse = (((pred - rgb) ** 2).mean(1) * m).sum() / m.sum().clamp(min=1.0)
        loss = mse
        if lambda_opaque > 0:
            loss = loss + lambda_opaque * ((1.0 - weights.sum(1)).clamp(min=0.0) * m).sum() / m.sum().clamp(min=1.0)
        if target_d is not None and lambda_d > 0:
            z = (weights * t).sum(1) / weights.sum(1).clamp(min=1e-6) * z_per_t
            ok = torch.isfinite(target_d)
            safe = torch.where(ok, target_d, torch.ones_like(target_d))
            rel = torch.where(ok, (z - safe).abs() / safe, torch.zeros_like(z))
            loss = loss + lambda_d * rel.sum() / ok.sum().clamp(min=1)
        if target_s is not None and lambda_s > 0:
            ok = torch.isfinite(target_s)
            if bool(ok.any()):
                zs = target_s[ok][:, None]
                w = weights[ok]
                acc = w.sum(1)
                spread = (w * ((t[ok] * z_per_t[ok][:, None]) - zs).abs()).sum(1) / zs[:, 0] / acc.clamp(min=1e-6)
                loss = loss + lambda_s * (spread + (1.0 - acc).clamp(min=0.0)).mean()
        return loss, mse.detach()

    return step
