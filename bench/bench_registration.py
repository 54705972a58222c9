"""Benchmark (ablation): registration variants on the study's own reconstructions, scored by the true TRE.

For every synthetic case `make study` reconstructed, the placed landmarks (results/recon/.../
landmarks_rec.fcsv) and the fused surface are registered to the pCT again in a scratch folder with
each variant: landmarks alone, landmarks refined robustly (anchored by the landmarks; also from the landmarks'
fit alone, with the foot-point steps of before 2026-12-25, and with the pairs
that lie over 1 mm inside the pCT's tissue dropped, where the surgery may have removed it), and refined by
plain ICP (coarse to fine, a single 2 mm distance, all vertices instead of the near ones). Each is
scored against the truth as :mod:`vict.qc` scores the study's (TRE at every landmark of the side,
placed or not, under the similarity that maps the SfM's camera centres onto the true ones).
Usage: ``python bench/bench_registration.py [SPECIMEN ...]``; results folder $VICT_RESULTS (default
results/).
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).parents[1]))

import json  # noqa: E402

from common import row, timer, write  # noqa: E402

from vict.io import read_ct, read_fcsv  # noqa: E402
from vict.qc import align_to_truth  # noqa: E402
from vict.register import RobustRefine, apply_transform, register_files  # noqa: E402


def _cameras(rec: Path) -> Path:
    """The cameras of the fused surface (fuse/cameras.json, the NeRF's), as the study registers with; an older
    study's folder: the SfM's."""
    return rec / "fuse/cameras.json" if (rec / "fuse/cameras.json").is_file() else rec / "sfm/cameras.json"


def true_landmarks(rec: Path, root: Path, interval: str, side: str) -> tuple[np.ndarray, np.ndarray]:
    """The side's CT landmarks (mm) and their true positions in the reconstruction's frame, under the
    similarity of the SfM's camera centres onto the true ones (as :func:`vict.qc.recon_qc` scores them)."""
    _, _, _, (s, R, t, _) = align_to_truth(_cameras(rec).parent, root / "truth", interval, side)
    sides = {m["label"]: m.get("side") for m in json.loads((root / "truth/anatomy.json").read_text())["landmarks"]}
    marks = read_fcsv(root / "landmarks_ct.fcsv")
    p_ct = np.array([marks.point(lab) for lab in marks.labels if sides.get(lab, side) == side])
    return p_ct, (p_ct - t) @ R / s

RESULTS = Path(os.environ.get("VICT_RESULTS", "results"))

VARIANTS = {
    "landmarks only": {"refine": "none"},
    "landmarks + robust (anchored, guarded)": {"refine": "robust"},
    "landmarks + robust, Gauss-Newton steps from one start": {
        "refine": "robust", "robust": RobustRefine(start_deg=0.0)},
    "landmarks + robust, foot-point steps (the default before 2026-12-25)": {
        "refine": "robust", "robust": RobustRefine(solver="foot-points")},
    "landmarks + robust, resection-aware (pairs > 1 mm inside pCT tissue dropped)": {
        "refine": "robust", "robust": RobustRefine(behind_mm=1.0)},
    "landmarks + ICP (study: 2 then 1 mm, near vertices)": {"icp": True, "icp_max_distance_mm": (2.0, 1.0),
                                                            "icp_near_factor": 1.5},
    "landmarks + ICP, 2 mm only, near vertices": {"icp": True, "icp_max_distance_mm": (2.0,), "icp_near_factor": 1.5},
    "landmarks + ICP, 2 then 1 mm, all vertices": {"icp": True, "icp_max_distance_mm": (2.0, 1.0),
                                                   "icp_near_factor": None},
}


def main(specimens: list[str]) -> int:
    cases = sorted(p for p in RESULTS.glob("recon/*/*/landmarks_rec.fcsv")
                   if not specimens or p.parts[-3] in specimens)
    if not cases:
        print(f"no placed landmarks under {RESULTS}/recon: run the study first", file=sys.stderr)
        return 2
    tre = {name: [] for name in VARIANTS}
    worst = {name: [] for name in VARIANTS}
    cts = {}
    with tempfile.TemporaryDirectory() as tmp, timer() as t:
        for lm in cases:
            rec, spec = lm.parent, lm.parts[-3]
            interval, side = rec.name.split("_")
            root = RESULTS / "specimens" / spec
            cts.setdefault(spec, read_ct(root / "pct"))
            p_ct, p_rec = true_landmarks(rec, root, interval, side)
            for name, opts in VARIANTS.items():
                out = Path(tmp) / spec / rec.name / name[:20].replace(" ", "_")
                report = register_files(root / "landmarks_ct.fcsv", lm, rec / "fuse/recon.stl",
                                        rec / "fuse/cameras.fcsv", out, pct=cts[spec],
                                        cameras_json=_cameras(rec), **opts)
                err = np.linalg.norm(apply_transform(np.array(report["rec_to_ct"]), p_rec) - p_ct, axis=1)
                tre[name].append(float(err.mean()))
                worst[name].append(float(err.max()))
            print(spec, rec.name, {k: round(v[-1], 2) for k, v in tre.items()}, flush=True)
        seconds = t()
    base = float(np.mean(tre["landmarks only"]))
    rows = []
    for name in VARIANTS:
        v = np.array(tre[name])
        rows.append(row(f"true TRE, {name}", round(float(v.mean()), 3), "mm", target=1.0,
                        baseline=round(base, 3) if name != "landmarks only" else None,
                        note=f"± {v.std(ddof=1) if len(v) > 1 else 0:.2f}, median {np.median(v):.2f}, max "
                             f"{v.max():.2f} mm; better than landmarks alone in "
                             f"{int(np.sum(v < np.array(tre['landmarks only'])))}/{len(v)} cases; worst landmark "
                             f"{np.max(worst[name]):.2f} mm"))
    rows.append(row("cases", len(cases), "", note=f"{', '.join(sorted({c.parts[-3] for c in cases}))}; {seconds:.0f} s"))
    write("registration", rows)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
