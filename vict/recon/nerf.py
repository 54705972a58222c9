"""A small instant-NGP style NeRF in plain PyTorch: encodings, field, volume renderer, trainer.

F(x, d) -> (sigma, c). Position goes through a multi-resolution hash encoding (Müller et al.,
"Instant Neural Graphics Primitives", SIGGRAPH 2022), the view direction through real spherical
harmonics; a density MLP maps the position code to log-density and geometry features, a colour
MLP maps those features and the direction code to RGB. Rendering is the discrete volume
rendering of Mildenhall et al. (NeRF, ECCV 2020):

    C = sum_k T_k (1 - exp(-sigma_k delta_k)) c_k,   T_k = exp(-sum_{j<k} sigma_j delta_j).

Sampling (coarse to fine) uses an occupancy grid: a coarse boolean grid over the unit cube,
refreshed from the field during training, defines a piecewise-constant density of samples
along each ray; ``n_samples`` points are drawn from it by stratified inverse-CDF sampling, so a
fixed number of field evaluations lands in occupied space (empty space is skipped) and every
tensor keeps a fixed shape (friendly to ``torch.compile``). Each sample's interval length is
the occupied length it stands for, ``delta_k = 1 / (K p(t_k))``, i.e. uniform steps through
occupied space, as ray marching with empty-space skipping takes them. Occupied cells are
treated as semi-opaque when building that density (transmittance 1/e per 3 cells), so samples
gather at the first occupied stretch of a ray instead of in never-seen space behind a wall.

Lighting (optional, :class:`TipLight` and :class:`Exposure`): an endoscope's light sits at the
camera, so a wall's brightness falls with its distance and changes as the scope moves, and the
camera's auto-exposure rescales whole frames. A static-radiance field can only explain a wall
that brightens as the scope nears it with fog in front of the camera. With the light modelled,
each sample's colour is lit at its own distance and each frame has a learned gain g_i:

    C = g_i sum_k w_k (t_ref / max(t_k, t_min))^p c_k,

with p = 2 / gamma for the inverse-square falloff seen through the video's display gamma
(power laws pass through it: (a b)^(1/gamma) = a^(1/gamma) b^(1/gamma)), as LightNeuS
(Batlle et al., MICCAI 2023) and endoscopic NeRFs model the tip light.

Geometry: the scene lives in the unit cube [0, 1]^3 (see :class:`SceneBox`); rays are
``o + t d`` with unit ``d`` in cube units; ``t`` converts to a camera z-depth with the
per-ray factor ``z_per_t`` = cos of the angle between the ray and the optical axis.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np

from vict.errors import VictError

if TYPE_CHECKING:
    import torch

__all__ = ["HashEncoding", "FrequencyEncoding", "sh_encoding", "NerfField", "TipLight", "Exposure",
           "OccupancyGrid", "SceneBox",
           "RenderOutput", "render_rays", "volume_weights", "RayBatch", "TrainResult", "train_field",
           "render_image", "resolve_device", "psnr", "visible_cells"]

log = logging.getLogger(__name__)

# The spatial hash of instant-NGP: XOR of coordinates times large primes (the first is 1 so
# that neighbouring x share cache lines).
_PRIMES = (1, 2654435761, 805459861)
_OCC_DEPTH_CELLS = 3.0
# Share of each ray's samples spread uniformly over [near, far], so that no stretch goes unseen.
_UNIFORM_SHARE = 1e-3
_PRIMES32 = tuple(p - (1 << 32) if p >= 1 << 31 else p for p in _PRIMES)

# Real spherical-harmonics constants (orthonormal on the sphere, Condon-Shortley phase).
_C0 = 0.28209479177387814
_C1 = 0.4886025119029199
_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
_C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154, -0.4570457994644658,
       1.445305721320277, -0.5900435899266435)


def resolve_device(device: str) -> "torch.device":
    """``"auto"`` -> CUDA when available, else CPU; ``"cpu"`` / ``"cuda"`` as given."""
    import torch

    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device not in ("cpu", "cuda"):
        raise ValueError(f"device must be 'auto', 'cpu' or 'cuda', got {device!r}")
    if device == "cuda" and not torch.cuda.is_available():
        raise VictError("NeRF device 'cuda' requested but torch sees no CUDA device; use device='auto' or 'cpu'")
    return torch.device(device)


def _module_base():
    import torch

    return torch.nn.Module


class HashEncoding(_module_base()):
    """Multi-resolution hash encoding of points in the unit cube.

    Level l has resolution ``N_l = floor(N_min * b^l)`` with ``b = exp((ln N_max - ln N_min) / (L - 1))``.
    A point's feature at level l is the trilinear interpolation of the table entries of the 8
    vertices of its cell. A vertex (i, j, k) indexes the table densely when the level's grid fits
    it, ``i | j << s | k << 2s`` with ``2^s >= N_l + 1`` and ``2^{3s} <= T`` (a power-of-two stride,
    so that dense and hashed levels share one XOR formula), else by the spatial hash
    ``(i * 1) XOR (j * 2654435761) XOR (k * 805459861) mod T``. Features of all levels are concatenated.

    All levels are encoded at once: one gather from the flattened (L * T, F) table with int64
    indices, trilinear weights built per corner on [B, L] tensors (levels innermost, so every
    elementwise op runs over contiguous memory).

    Parameters
    ----------
    levels
        Number of levels L.
    log2_table_size
        T = 2^log2_table_size entries per level.
    features
        F features per entry; the output has L * F channels.
    base_resolution, max_resolution
        N_min and N_max.
    """

    def __init__(self, *, levels: int = 16, log2_table_size: int = 15, features: int = 2,
                 base_resolution: int = 16, max_resolution: int = 512) -> None:
        import torch

        super().__init__()
        if levels < 1 or features < 1 or log2_table_size < 4:
            raise ValueError("need levels >= 1, features >= 1, log2_table_size >= 4")
        self.levels, self.features = levels, features
        self.table_size = 1 << log2_table_size
        growth = math.exp((math.log(max_resolution) - math.log(base_resolution)) / max(levels - 1, 1))
        res = [int(math.floor(base_resolution * growth ** lv)) for lv in range(levels)]
        self.register_buffer("resolution", torch.tensor(res, dtype=torch.float32), persistent=False)
        shifts = [math.ceil(math.log2(r + 1)) for r in res]
        dense = [3 * s <= log2_table_size for s in shifts]
        self.register_buffer("dense", torch.tensor(dense), persistent=False)
        # Per axis and level, the multiplier of the vertex coordinate: powers of two (dense levels)
        # or the hash primes; int32 arithmetic wraps modulo 2^32, which leaves the low bits that
        # index the table exact and halves the memory traffic that bounds this step on a CPU.
        mult = [[1 << (a * s) for a in range(3)] if d else list(_PRIMES32) for s, d in zip(shifts, dense)]
        self.register_buffer("mult", torch.tensor(mult, dtype=torch.int32).T.contiguous(), persistent=False)
        self.register_buffer("offset", torch.arange(levels, dtype=torch.int64) * self.table_size, persistent=False)
        if levels * self.table_size >= 1 << 31:
            raise ValueError("levels * 2^log2_table_size must stay below 2^31 (int32 table rows)")
        self.register_buffer("offset32", self.offset.to(torch.int32), persistent=False)
        # Small uniform init as instant-NGP: the field starts near zero and smooth.
        self.table = torch.nn.Parameter(torch.empty(levels * self.table_size, features).uniform_(-1e-4, 1e-4))

    @property
    def out_dim(self) -> int:
        return self.levels * self.features

    def vertex_index(self, ijk: "torch.Tensor") -> "torch.Tensor":
        """Row of the flat table for integer vertices ``ijk`` [..., L, 3] (one vertex per level)."""
        m = self.mult.T.long()
        h = (ijk[..., 0] * m[:, 0]) ^ (ijk[..., 1] * m[:, 1]) ^ (ijk[..., 2] * m[:, 2])
        return (h & (self.table_size - 1)) + self.offset

    def corners(self, x: "torch.Tensor") -> tuple["torch.Tensor", "torch.Tensor"]:
        """Table rows [B, L, 8] (int32) and trilinear weights [B, L, 8] of points ``x`` [B, 3] (clamped)."""
        import torch

        with torch.no_grad():
            x = x.clamp(0.0, 1.0)
            b = x.shape[0]
            hashes, weights = [], []
            for a in range(3):
                pos = x[:, a:a + 1] * self.resolution  # [B, L]
                lo = torch.floor(pos)
                frac = pos - lo
                h0 = lo.to(torch.int32) * self.mult[a]
                hashes.append((h0, h0 + self.mult[a]))
                weights.append((1.0 - frac, frac))
            # Corners written in place: no stacking copies, and int32 until the gather.
            idx = torch.empty((b, self.levels, 8), dtype=torch.int32, device=x.device)
            w = torch.empty((b, self.levels, 8), dtype=x.dtype, device=x.device)
            for i in range(2):
                for j in range(2):
                    hij, wij = hashes[0][i] ^ hashes[1][j], weights[0][i] * weights[1][j]
                    for k in range(2):
                        c = 4 * i + 2 * j + k
                        torch.bitwise_xor(hij, hashes[2][k], out=idx[..., c])
                        torch.mul(wij, weights[2][k], out=w[..., c])
            idx.bitwise_and_(self.table_size - 1).add_(self.offset32[:, None])
            return idx, w

    def forward(self, x: "torch.Tensor") -> "torch.Tensor":
        """Encode points ``x`` [B, 3] in [0, 1]^3 (clamped) -> [B, L * F]."""
        b = x.shape[0]
        idx, w = self.corners(x)
        return _interpolate_table(self.table, idx, w).view(b, -1)


def _interpolate_table(table: "torch.Tensor", idx: "torch.Tensor", w: "torch.Tensor") -> "torch.Tensor":
    """sum_c w[..., c] table[idx[..., c]] for idx (int32), w [B, L, 8] -> [B, L, F], differentiable in ``table``."""
    import torch

    class _Interp(torch.autograd.Function):
        # Forward: embedding_bag fuses the gather and the weighted sum (int32 rows are fine
        # there). Backward: one index_add_ into the flat table with int64 indices (int32, embedding_bag's own backward and
        # index_select's 2-D scatter were all slower on the CPU).
        @staticmethod
        def forward(ctx, tab, idx_, w_):
            ctx.save_for_backward(idx_, w_)
            ctx.shape = tab.shape
            out = torch.nn.functional.embedding_bag(idx_.reshape(-1, 8), tab, per_sample_weights=w_.reshape(-1, 8),
                                                    mode="sum")
            return out.view(*idx_.shape[:-1], tab.shape[1])

        @staticmethod
        def backward(ctx, grad):
            idx_, w_ = ctx.saved_tensors
            n, f = ctx.shape
            g = (grad[..., None, :] * w_[..., None]).reshape(-1)
            flat_idx = ((idx_.long() * f)[..., None] + torch.arange(f, device=idx_.device)).reshape(-1)
            return torch.zeros(n * f, dtype=grad.dtype, device=grad.device).index_add_(0, flat_idx, g).view(n, f), \
                None, None

    return _Interp.apply(table, idx, w)


class FrequencyEncoding(_module_base()):
    """NeRF's positional encoding [x, sin(2^k pi x), cos(2^k pi x)], k < octaves (the no-hash baseline)."""

    def __init__(self, *, octaves: int = 10) -> None:
        import torch

        super().__init__()
        self.register_buffer("freqs", (2.0 ** torch.arange(octaves, dtype=torch.float32)) * math.pi,
                             persistent=False)

    @property
    def out_dim(self) -> int:
        return 3 + 6 * len(self.freqs)

    def forward(self, x: "torch.Tensor") -> "torch.Tensor":
        import torch

        arg = (x[:, :, None] * self.freqs).reshape(x.shape[0], -1)
        return torch.cat([x, torch.sin(arg), torch.cos(arg)], -1)


def sh_encoding(dirs: "torch.Tensor", degree: int = 4) -> "torch.Tensor":
    """Real spherical harmonics of unit directions, bands l < ``degree`` -> [..., degree^2].

    Ordering per band m = -l..l; constants are the orthonormal real SH with the Condon-Shortley
    phase (as in instant-NGP and Plenoxels): Y_0^0 = 0.28209479,
    (Y_1^-1, Y_1^0, Y_1^1) = sqrt(3 / (4 pi)) (-y, z, -x), and so on up to l = 3.

    Parameters
    ----------
    dirs
        [..., 3] unit vectors.
    degree
        1 to 4 bands.
    """
    import torch

    if not 1 <= degree <= 4:
        raise ValueError(f"degree must be 1..4, got {degree}")
    x, y, z = dirs[..., 0], dirs[..., 1], dirs[..., 2]
    out = [torch.full_like(x, _C0)]
    if degree > 1:
        out += [-_C1 * y, _C1 * z, -_C1 * x]
    if degree > 2:
        xx, yy, zz = x * x, y * y, z * z
        out += [_C2[0] * x * y, _C2[1] * y * z, _C2[2] * (2.0 * zz - xx - yy), _C2[3] * x * z,
                _C2[4] * (xx - yy)]
    if degree > 3:
        out += [_C3[0] * y * (3.0 * xx - yy), _C3[1] * x * y * z, _C3[2] * y * (4.0 * zz - xx - yy),
                _C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy), _C3[4] * x * (4.0 * zz - xx - yy),
                _C3[5] * z * (xx - yy), _C3[6] * x * (xx - 3.0 * yy)]
    return torch.stack(out, -1)


def _mlp(n_in: int, hidden: int, n_out: int, layers: int):
    import torch

    mods, d = [], n_in
    for _ in range(layers):
        mods += [torch.nn.Linear(d, hidden), torch.nn.ReLU()]
        d = hidden
    mods.append(torch.nn.Linear(d, n_out))
    return torch.nn.Sequential(*mods)


class NerfField(_module_base()):
    """F(x, d) -> (sigma, rgb): position encoding -> density MLP -> (log sigma, geometry features);
    features + SH(d) -> colour MLP -> sigmoid RGB. Density is a truncated exponential
    ``exp(clamp(s, max=11))`` (instant-NGP's activation; the clamp keeps it finite).

    Parameters
    ----------
    encoding
        ``"hash"`` (:class:`HashEncoding`) or ``"frequency"`` (:class:`FrequencyEncoding`, the baseline).
    levels, log2_table_size, features, max_resolution
        Hash-grid settings.
    octaves
        Frequency-encoding octaves.
    hidden, layers
        Width and number of hidden layers of both MLPs.
    geo_features
        Geometry features passed from the density to the colour MLP.
    sh_degree
        Bands of the direction encoding.
    """

    def __init__(self, *, encoding: Literal["hash", "frequency"] = "hash", levels: int = 16,
                 log2_table_size: int = 15, features: int = 2, max_resolution: int = 512, octaves: int = 10,
                 hidden: int = 24, layers: int = 1, geo_features: int = 15, sh_degree: int = 4) -> None:
        super().__init__()
        if encoding == "hash":
            self.encoder = HashEncoding(levels=levels, log2_table_size=log2_table_size, features=features,
                                        max_resolution=max_resolution)
        elif encoding == "frequency":
            self.encoder = FrequencyEncoding(octaves=octaves)
        else:
            raise ValueError(f"encoding must be 'hash' or 'frequency', got {encoding!r}")
        self.sh_degree = sh_degree
        self.density_mlp = _mlp(self.encoder.out_dim, hidden, 1 + geo_features, layers)
        self.color_mlp = _mlp(geo_features + sh_degree ** 2, hidden, 3, layers + 1)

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


@dataclass(frozen=True)
class TipLight:
    """Light at the camera: a sample at distance t is lit by ``(t_ref / max(t, t_min))^power``.

    ``power`` is the falloff exponent in the frames' (display-encoded) values: 2 / gamma for an
    inverse-square light seen through a display gamma. Distances are in the units of ``t``
    (cube units when rendering); ``t_ref`` only sets the scale of the radiance the field learns.
    """

    power: float
    """Exponent of the falloff in the frames' values (0: no falloff)."""
    t_ref: float
    """Reference distance where the factor is 1."""
    t_min: float
    """Distances below this count as this (keeps the factor finite at the camera)."""

    def factor(self, t: "torch.Tensor") -> "torch.Tensor":
        """Illumination factor [...] of samples at distances ``t`` [...]."""
        return (self.t_ref / t.clamp(min=self.t_min)) ** self.power


class Exposure(_module_base()):
    """A learned exposure gain per frame, ``g_i = exp(s_i)`` (s_i = 0 at the start).

    Frames that no training ray comes from (held out) take the gain interpolated in log over their
    neighbours in frame order (:meth:`gains`), as an auto-exposure changes smoothly.
    """

    def __init__(self, n_frames: int, *, device=None) -> None:
        import torch

        super().__init__()
        self.log_gain = torch.nn.Parameter(torch.zeros(n_frames, device=device))

    def forward(self, frame: "torch.Tensor") -> "torch.Tensor":
        """Gain [R] of rays from frames ``frame`` [R] (int64)."""
        import torch

        return torch.exp(self.log_gain[frame])

    def gains(self, trained: np.ndarray) -> np.ndarray:
        """Gain [N] of every frame: learned for ``trained`` (bool [N]), interpolated for the others."""
        s = self.log_gain.detach().cpu().numpy().astype(np.float64)
        idx = np.flatnonzero(trained)
        if len(idx) == 0:
            return np.ones(len(s))
        return np.exp(np.interp(np.arange(len(s)), idx, s[idx]))


@dataclass
class SceneBox:
    """Similarity from world (SfM units) to the unit cube: ``x_unit = (x_world - lo) * scale``."""

    lo: np.ndarray
    """(3,) world corner mapped to the origin."""
    scale: float
    """Unit-cube units per world unit."""

    @classmethod
    def from_points(cls, pts_world: np.ndarray, *, margin: float = 0.05) -> "SceneBox":
        """The cube that holds ``pts_world`` (N, 3), centred, with a relative margin."""
        lo, hi = pts_world.min(0), pts_world.max(0)
        side = float((hi - lo).max()) * (1.0 + 2.0 * margin)
        if side <= 0:
            raise VictError("cannot bound the scene: all camera centres and points coincide; check cameras.json")
        centre = 0.5 * (lo + hi)
        return cls(lo=centre - 0.5 * side, scale=1.0 / side)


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

    def update(self, density_fn, *, generator: "torch.Generator", threshold: float, decay: float = 0.95,
               all_cells: bool = False, chunk: int = 16384) -> None:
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
            sig = torch.cat([density_fn(x[i:i + chunk]) for i in range(0, len(x), chunk)])
        flat.mul_(decay)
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
                  resolution: int, steps: int = 256, dilate: int = 1, chunk: int = 4096) -> "torch.Tensor":
    """Bool [n, n, n] grid of the cells that rays ``o + t d``, ``near <= t <= far`` cross, dilated by
    ``dilate`` cells (so that the sparse rays given miss no cell between them)."""
    import torch

    n = resolution
    hit = torch.zeros(n ** 3, dtype=torch.bool, device=origins.device)
    s = (torch.arange(steps, device=origins.device) + 0.5) / steps
    for i in range(0, len(origins), chunk):
        t = near[i:i + chunk, None] + (far - near)[i:i + chunk, None] * s
        p = origins[i:i + chunk, None, :] + dirs[i:i + chunk, None, :] * t[..., None]
        ijk = (p * n).long().clamp(0, n - 1).reshape(-1, 3)
        hit[(ijk[:, 0] * n + ijk[:, 1]) * n + ijk[:, 2]] = True
    grid = hit.view(1, 1, n, n, n).float()
    if dilate > 0:
        grid = torch.nn.functional.max_pool3d(grid, 2 * dilate + 1, stride=1, padding=dilate)
    return grid[0, 0] > 0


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


def _composite(weights: "torch.Tensor", rgb: "torch.Tensor", t: "torch.Tensor", light: TipLight | None,
               gain: "torch.Tensor | None") -> "torch.Tensor":
    """sum_k w_k L(t_k) c_k, times the ray's gain: [R, K], [R, K, 3], [R, K] -> [R, 3]."""
    w = weights if light is None else weights * light.factor(t)
    out = (w[..., None] * rgb).sum(1)
    return out if gain is None else out * gain[:, None]


def _sample_along(origins, dirs, near, far, n_samples, occupancy, generator, perturb, n_candidates):
    """Stratified inverse-CDF samples t [R, K] and their interval lengths delta [R, K]."""
    import torch

    r = origins.shape[0]
    if perturb:
        jitter = torch.rand(r, n_samples, generator=generator).to(origins.device)
    else:
        jitter = torch.full((r, n_samples), 0.5, device=origins.device)
    return _sample_with_jitter(origins, dirs, near, far, n_samples, occupancy, jitter, n_candidates)


def render_rays(field: "NerfField", origins: "torch.Tensor", dirs: "torch.Tensor", near: "torch.Tensor",
                far: "torch.Tensor", *, n_samples: int = 48, occupancy: OccupancyGrid | None = None,
                generator: "torch.Generator | None" = None, perturb: bool = False,
                n_candidates: int = 128, light: TipLight | None = None,
                gain: "torch.Tensor | None" = None) -> RenderOutput:
    """Volume-render rays ``o + t d`` (cube units, unit ``d``) between ``near`` and ``far`` [R].

    Returns colour, expected and weight-median depth along the ray, weights, samples and opacity.
    ``perturb`` jitters the strata (training); off, sampling is deterministic. ``light`` lights
    each sample at its distance from the ray's origin (the camera), ``gain`` [R] scales each
    ray's colour (the frame's exposure).
    """
    import torch

    t, delta = _sample_along(origins, dirs, near, far, n_samples, occupancy, generator, perturb, n_candidates)
    r, k = t.shape
    pts = (origins[:, None, :] + dirs[:, None, :] * t[..., None]).reshape(-1, 3)
    sigma, rgb = field(pts, dirs[:, None, :].expand(r, k, 3).reshape(-1, 3))
    weights, _ = volume_weights(sigma.view(r, k), delta)
    opacity = weights.sum(1)
    rgb_out = _composite(weights, rgb.view(r, k, 3), t, light, gain)
    depth = (weights * t).sum(1) / opacity.clamp(min=1e-6)
    cum = torch.cumsum(weights, 1)
    med_idx = torch.searchsorted(cum.detach(), (0.5 * opacity.detach())[:, None].contiguous()).clamp(max=k - 1)
    depth_median = torch.gather(t, 1, med_idx)[:, 0]
    return RenderOutput(rgb=rgb_out, depth=depth, depth_median=depth_median, weights=weights, t=t,
                        opacity=opacity)


@dataclass
class RayBatch:
    """Every pixel ray of a set of views, flattened (cube units)."""

    origins: "torch.Tensor"
    """[R, 3]."""
    dirs: "torch.Tensor"
    """[R, 3] unit."""
    near: "torch.Tensor"
    """[R]."""
    far: "torch.Tensor"
    """[R]."""
    z_per_t: "torch.Tensor"
    """[R] camera z-depth per unit of t in world units: cos(angle to the optical axis) / scale."""
    rgb: "torch.Tensor | None" = None
    """[R, 3] target colours in [0, 1]."""
    mask: "torch.Tensor | None" = None
    """[R] bool, pixels that count in the colour loss."""
    depth: "torch.Tensor | None" = None
    """[R] target z-depth (world units), NaN where none."""
    sparse_depth: "torch.Tensor | None" = None
    """[R] z-depth of the SfM's sparse points seen through the pixel (world units), NaN where none."""
    frame: "torch.Tensor | None" = None
    """[R] int64 index of the ray's frame (for a per-frame :class:`Exposure`)."""


def pixel_rays(K: np.ndarray, cam_from_world: np.ndarray, box: SceneBox, width: int, height: int, *,
               near: float) -> dict[str, np.ndarray]:
    """Rays of every pixel of one view (pixel centres at u + 0.5), in cube units, row-major [H * W].

    ``near`` is in world units. ``far`` is where the ray leaves the unit cube.
    """
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1).reshape(-1, 3)
    norm = np.linalg.norm(rays_cam, axis=1)
    rot = cam_from_world[:3, :3]
    centre_w = -rot.T @ cam_from_world[:3, 3]
    dirs = (rays_cam / norm[:, None]) @ rot  # world = R^T cam, as row vectors
    origin = (centre_w - box.lo) * box.scale
    # Slab test against [0, 1]^3 for the exit distance.
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / np.where(np.abs(dirs) < 1e-12, 1e-12, dirs)
        t0, t1 = (0.0 - origin) * inv, (1.0 - origin) * inv
    near_c = near * box.scale
    far = np.maximum(np.maximum(t0, t1).min(1), near_c + 1e-3)
    return {"origins": np.broadcast_to(origin, dirs.shape).astype(np.float32), "dirs": dirs.astype(np.float32),
            "near": np.full(len(dirs), near_c, np.float32), "far": far.astype(np.float32),
            "z_per_t": (1.0 / norm / box.scale).astype(np.float32)}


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
                lambda_opaque: float = 0.0) -> TrainResult:
    """Optimise ``field_`` on ``rays`` with L = MSE(rgb) + lambda_d L_depth + lambda_sparse L_sparse.

    The depth term is the mean of |z - z*| / z* over rays with a finite target z* (stereo depth),
    a relative error so that its weight does not depend on the SfM's arbitrary unit. The sparse
    term (rays through the SfM's sparse points, ``rays.sparse_depth``) asks more of the ray, as
    DS-NeRF does: its weights must lie at the point's depth, sum_k w_k |z_k - z*| / z* over
    sum_k w_k, and the ray must be opaque there, + (1 - sum_k w_k); the expected depth alone can be
    right with a floater in front of the surface and mass behind it. Adam with
    instant-NGP's betas (0.9, 0.99) and eps 1e-15; ``optimizer`` continues a previous one (rounds).
    ``light`` and ``exposure`` (with ``rays.frame``) model the tip light and each frame's gain;
    the exposure's gains are optimised with the field. ``lambda_opaque`` weighs + mean(1 - sum_k w_k)
    over the masked rays: in a closed cavity every pixel sees tissue, so a dark pixel is a far or
    dim wall, not empty space in front of a black background.

    Raises
    ------
    VictError
        When the loss becomes NaN (training diverged).
    """
    import torch

    dev = rays.origins.device
    params = list(field_.parameters()) + (list(exposure.parameters()) if exposure is not None else [])
    if exposure is not None and rays.frame is None:
        raise ValueError("an Exposure needs rays.frame (the frame index of every ray)")
    if optimizer is None:
        optimizer = torch.optim.Adam(params, lr=lr, betas=(0.9, 0.99), eps=1e-15, fused=True)
    n_rays = rays.origins.shape[0]
    has_depth = rays.depth is not None and lambda_d > 0
    has_sparse = rays.sparse_depth is not None and lambda_sparse > 0
    step = _make_step(field_, n_samples, light, lambda_opaque)
    result = TrainResult(iterations=0, seconds=0.0)
    start = time.perf_counter()
    mse_acc, n_acc = 0.0, 0
    for it in range(start_iteration, start_iteration + iterations):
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
        loss, mse = step(rays.origins[idx], rays.dirs[idx], rays.near[idx], rays.far[idx], rays.z_per_t[idx],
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


def _make_step(field_: "NerfField", n_samples: int, light: TipLight | None = None, lambda_opaque: float = 0.0):
    """The differentiable part of one iteration: render a batch and return (loss, colour MSE)."""
    import torch

    def step(origins, dirs, near, far, z_per_t, rgb, mask, target_d, jitter, occupancy, lambda_d,
             target_s=None, lambda_s=0.0, gain=None):
        t, delta = _sample_with_jitter(origins, dirs, near, far, n_samples, occupancy, jitter)
        r, k = t.shape
        pts = (origins[:, None, :] + dirs[:, None, :] * t[..., None]).reshape(-1, 3)
        sigma, col = field_(pts, dirs[:, None, :].expand(r, k, 3).reshape(-1, 3))
        weights, _ = volume_weights(sigma.view(r, k), delta)
        pred = _composite(weights, col.view(r, k, 3), t, light, gain)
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


def _sample_with_jitter(origins, dirs, near, far, n_samples, occupancy, jitter, n_candidates: int = 128):
    """:func:`_sample_along` with the strata jitter given (so the caller owns the random stream)."""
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
        # samples gather at the first occupied stretch rather than in unseen space behind a wall.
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


def render_image(field_: "NerfField", rays: dict, *, n_samples: int, occupancy: OccupancyGrid | None,
                 chunk_points: int = 16384, light: TipLight | None = None) -> dict[str, np.ndarray]:
    """Render flattened rays (a :func:`pixel_rays` dict of arrays) -> rgb [R, 3], z-depth and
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
