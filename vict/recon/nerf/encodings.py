"""Field components: the position and direction encodings the field's MLPs read.

Position goes through a multi-resolution hash encoding (Müller et al., "Instant Neural Graphics
Primitives", SIGGRAPH 2022; :class:`HashEncoding`) or NeRF's frequency encoding (the no-hash
baseline; :class:`FrequencyEncoding`), the view direction through real spherical harmonics
(:func:`sh_encoding`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from vict.recon.nerf.base import module_base

if TYPE_CHECKING:
    import torch

__all__ = ["HashEncoding", "FrequencyEncoding", "sh_encoding"]

# The spatial hash of instant-NGP: XOR of coordinates times large primes (the first is 1 so
# that neighbouring x share cache lines).
_PRIMES = (1, 2654435761, 805459861)
_PRIMES32 = tuple(p - (1 << 32) if p >= 1 << 31 else p for p in _PRIMES)

# Real spherical-harmonics constants (orthonormal on the sphere, Condon-Shortley phase).
_C0 = 0.28209479177387814
_C1 = 0.4886025119029199
_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
_C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154, -0.4570457994644658,
       1.445305721320277, -0.5900435899266435)


class HashEncoding(module_base()):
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

    def corner_weights(self, x: "torch.Tensor") -> "torch.Tensor":
        """The trilinear weights [B, L, 8] of :meth:`corners`, differentiable in ``x`` (same corner order)."""
        import torch

        pos = x.clamp(0.0, 1.0)[:, :, None] * self.resolution  # [B, 3, L]
        frac = pos - torch.floor(pos).detach()
        wx, wy, wz = ((1.0 - frac[:, a], frac[:, a]) for a in range(3))
        return torch.stack([wx[i] * wy[j] * wz[k] for i in range(2) for j in range(2) for k in range(2)], -1)

    def forward(self, x: "torch.Tensor") -> "torch.Tensor":
        """Encode points ``x`` [B, 3] in [0, 1]^3 (clamped) -> [B, L * F].

        Differentiable in the table and, when ``x`` requires a gradient (pose refinement), in ``x``
        through the trilinear weights: d f / d x = sum_c (d w_c / d x) table[idx_c].
        """
        import torch

        b = x.shape[0]
        idx, w = self.corners(x)
        out = _interpolate_table(self.table, idx, w)
        if x.requires_grad and torch.is_grad_enabled():
            w_x = self.corner_weights(x)
            # zero in value; its gradient reaches x only (the table's comes from the fast path above)
            out = out + torch.nn.functional.embedding_bag(
                idx.reshape(-1, 8), self.table.detach(), per_sample_weights=(w_x - w_x.detach()).reshape(-1, 8),
                mode="sum").view(out.shape)
        return out.view(b, -1)


def _scatter_columns(grad: "torch.Tensor", idx: "torch.Tensor", w: "torch.Tensor", n: int, f: int) -> "torch.Tensor":
    """The table's gradient [n, f]: every corner's weighted output gradient added into its row, one 1-D
    ``index_add_`` per feature column sharing one int64 row index. In the same run it was 1.7x faster (table
    forward + backward; the field's step 1.5x) than one ``index_add_`` into the flattened table with a
    ``row * f + feature`` index, and it adds in the same order, so the gradients are bitwise equal
    (bench/bench_hash_backward.py). int32 indices, embedding_bag's own backward and index_put_ were slower."""
    import torch

    rows = idx.reshape(-1).long()
    cols = [torch.zeros(n, dtype=grad.dtype, device=grad.device).index_add_(0, rows, (grad[..., k:k + 1] * w).reshape(-1))
            for k in range(f)]
    return torch.stack(cols, 1)


def _interpolate_table(table: "torch.Tensor", idx: "torch.Tensor", w: "torch.Tensor") -> "torch.Tensor":
    """sum_c w[..., c] table[idx[..., c]] for idx (int32), w [B, L, 8] -> [B, L, F], differentiable in ``table``
    (backward: :func:`_scatter_columns`, looked up at call time so that a benchmark can swap it)."""
    import torch

    scatter = _scatter_columns

    class _Interp(torch.autograd.Function):
        # Forward: embedding_bag fuses the gather and the weighted sum (int32 rows are fine there).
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
            return scatter(grad, idx_, w_, *ctx.shape), None, None

    return _Interp.apply(table, idx, w)


class FrequencyEncoding(module_base()):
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
