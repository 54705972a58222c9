"""Shared helpers of the benchmarks: timing, peak memory, and the results format.

Every benchmark writes ``bench/results/<name>.json`` holding
``{"benchmark", "machine", "rows": [{"metric", "value", "unit", "target", "baseline", "ratio", "note"}]}``;
``bench/run_all.py`` runs them all and renders the Markdown table the README quotes.
"""

from __future__ import annotations

import json
import os
import platform
import resource
import time
from contextlib import contextmanager
from pathlib import Path

RESULTS = Path(__file__).parent / "results"


def machine() -> str:
    """A one-line description of the machine the numbers come from."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{os.cpu_count()} cores ({cpu}), Python {platform.python_version()}"


@contextmanager
def timer():
    """``with timer() as t: ...; t()`` gives the wall seconds of the block."""
    start = time.perf_counter()
    elapsed = [None]
    yield lambda: elapsed[0] if elapsed[0] is not None else time.perf_counter() - start
    elapsed[0] = time.perf_counter() - start


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, in MB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def row(metric, value, unit="", *, target=None, baseline=None, note=""):
    ratio = None
    if baseline not in (None, 0) and value not in (None, 0):
        ratio = round(float(baseline) / float(value), 2)
    return {"metric": metric, "value": value, "unit": unit, "target": target, "baseline": baseline,
            "ratio": ratio, "note": note}


def write(name: str, rows: list[dict], **extra) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps({"benchmark": name, "machine": machine(), "rows": rows, **extra}, indent=2))
    print(json.dumps(rows, indent=2))
    return path


def true_sparse_views(names, depth, valid, poses, K, *, n_points: int = 200, noise_rel: float = 0.01, seed: int = 0):
    """Sparse depth supervision from true depth, as an SfM would give it: per frame ``n_points`` pixels drawn
    among ``valid`` (finite depth), their z-depth with ``noise_rel`` relative Gaussian noise (about COLMAP's
    points against the truth on synth01). Returns (cameras.json frames with ``observations`` (u, v, z), the
    (M, 3) world points). ``depth``/``valid`` are [N, H, W], ``poses`` N cam_from_world 4x4, ``K`` 3x3."""
    import numpy as np

    h, w = depth.shape[1:]
    rng = np.random.default_rng(seed)
    u, v = (a.reshape(-1) for a in np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5))
    K_inv = np.linalg.inv(np.asarray(K, float))
    frames, points = [], []
    for name, z_all, ok, pose in zip(names, depth, valid, poses):
        z_all, pose = z_all.reshape(-1), np.asarray(pose, float)
        cand = np.flatnonzero(ok.reshape(-1) & np.isfinite(z_all))
        sel = rng.choice(cand, min(n_points, len(cand)), replace=False)
        cam = (np.stack([u[sel], v[sel], np.ones(len(sel))], 1) @ K_inv.T) * z_all[sel, None]
        points.append((cam - pose[:3, 3]) @ pose[:3, :3])
        z_obs = z_all[sel] * (1.0 + noise_rel * rng.standard_normal(len(sel)))
        frames.append({"name": str(name), "cam_from_world": pose.tolist(),
                       "observations": np.column_stack([u[sel], v[sel], z_obs]).round(4).tolist()})
    return frames, np.concatenate(points)
