"""Benchmark: the hash grid's backward pass, which took over half of the NeRF stage's time (py-spy on a study job).

The table's gradient is a scatter-add of every corner's weighted output gradient into the table. The library
(:func:`vict.recon.nerf.encodings._scatter_columns`) does one 1-D ``index_add_`` per feature column, sharing one
int64 row index; the baseline, kept here as it was, did one ``index_add_`` into the flattened table with a
``row * F + feature`` index. Both add every row's contributions in the same order, so the gradients must be
bitwise equal (checked). Timed: the default field's forward + backward on one training batch (1024 rays x 32
samples), one torch thread, with the library's backward and with the baseline's, in the same run.

Usage: ``python bench/bench_hash_backward.py``; writes bench/results/hash_backward.json.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).parents[1]))

import torch  # noqa: E402
from common import row, write  # noqa: E402

from vict.recon import nerf as N  # noqa: E402
from vict.recon.nerf import encodings as E  # noqa: E402
from vict.recon.nerf_stage import preset  # noqa: E402

REPEATS = 9


def flat_backward(grad: torch.Tensor, idx: torch.Tensor, w: torch.Tensor, n: int, f: int) -> torch.Tensor:
    """The baseline: one index_add_ into the flattened table (n * f) with a row * f + feature index."""
    g = (grad[..., None, :] * w[..., None]).reshape(-1)
    flat_idx = ((idx.long() * f)[..., None] + torch.arange(f, device=idx.device)).reshape(-1)
    return torch.zeros(n * f, dtype=grad.dtype, device=grad.device).index_add_(0, flat_idx, g).view(n, f)


def _median_time(fn) -> float:
    ts = []
    for _ in range(REPEATS):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return sorted(ts)[len(ts) // 2]


def main() -> int:
    torch.set_num_threads(1)
    cfg = preset("default")
    torch.manual_seed(0)
    field = N.NerfField(levels=cfg.levels, log2_table_size=cfg.log2_table_size, max_resolution=cfg.max_resolution,
                        hidden=cfg.hidden)
    g = torch.Generator().manual_seed(1)
    b = cfg.batch_rays * cfg.samples
    pts = torch.rand(b, 3, generator=g) * 0.5 + 0.25
    dirs = torch.nn.functional.normalize(torch.randn(b, 3, generator=g), dim=1)
    enc = field.encoder
    idx, w = enc.corners(pts)
    out = E._interpolate_table(enc.table, idx, w)
    grad_out = torch.randn(out.shape, generator=g)
    n, f = enc.table.shape
    # the library's table gradient against the baseline's: bitwise equal
    lib = torch.autograd.grad(out, enc.table, grad_out)[0]
    base = flat_backward(grad_out, idx, w, n, f)
    equal = bool(torch.equal(lib, base))

    def library_backward():
        o = E._interpolate_table(enc.table, idx, w)
        torch.autograd.grad(o, enc.table, grad_out)

    def baseline_backward():
        E._scatter_columns = flat_backward
        try:
            library_backward()
        finally:
            E._scatter_columns = library

    def step():
        field.zero_grad(set_to_none=True)
        s, c = field(pts, dirs)
        (s.sum() + c.sum()).backward()

    library = E._scatter_columns
    t_lib, t_base, t_step = _median_time(library_backward), _median_time(baseline_backward), _median_time(step)
    E._scatter_columns = flat_backward  # the whole step again, with the baseline's backward
    try:
        t_step_base = _median_time(step)
    finally:
        E._scatter_columns = library
    note = f"{cfg.batch_rays} rays x {cfg.samples} samples, {cfg.levels} levels x 2^{cfg.log2_table_size} x {f}; median of {REPEATS}"
    rows = [
        row("table forward + backward, per-feature index_add_ (library)", round(t_lib * 1e3, 1), "ms",
            baseline=round(t_base * 1e3, 1), note=note),
        row("table forward + backward, flattened index_add_ (baseline)", round(t_base * 1e3, 1), "ms", note=note),
        row("speed-up of the table's forward + backward", round(t_base / t_lib, 2), "x", note="same run"),
        row("gradients bitwise equal to the baseline's", int(equal), "", note="1 = yes: training is unchanged"),
        row("whole field forward + backward (a training step's field), library", round(t_step * 1e3, 1), "ms",
            baseline=round(t_step_base * 1e3, 1), note=note),
        row("whole field forward + backward, baseline backward", round(t_step_base * 1e3, 1), "ms", note=note),
    ]
    write("hash_backward", rows)
    return 0 if equal else 1


if __name__ == "__main__":
    sys.exit(main())
