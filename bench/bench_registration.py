"""Benchmark (ablation): registration variants on the study's own reconstructions, scored by the true TRE.

For every synthetic case `make study` reconstructed, the placed landmarks (results/recon/.../
landmarks_rec.fcsv) and the fused surface are registered to the pCT again in a scratch folder with
each variant: landmarks alone, and landmarks refined by ICP (the study's schedule, a single 2 mm
distance, all vertices instead of the near ones). Each is scored against the truth with
:mod:`vict.qc` (TRE at every landmark of the side, placed or not, and the registered surface's
displacement). Usage: ``python bench/bench_registration.py [SPECIMEN ...]``; results folder
$VICT_RESULTS (default results/).
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).parents[1]))

from common import row, timer, write  # noqa: E402

from vict.io import read_ct  # noqa: E402
from vict.qc import recon_qc  # noqa: E402
from vict.register import register_files  # noqa: E402

RESULTS = Path(os.environ.get("VICT_RESULTS", "results"))

VARIANTS = {
    "landmarks only": {"icp": False},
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
    disp = {name: [] for name in VARIANTS}
    cts = {}
    with tempfile.TemporaryDirectory() as tmp, timer() as t:
        for lm in cases:
            rec, spec = lm.parent, lm.parts[-3]
            interval, side = rec.name.split("_")
            root = RESULTS / "specimens" / spec
            cts.setdefault(spec, read_ct(root / "pct"))
            for name, opts in VARIANTS.items():
                out = Path(tmp) / spec / rec.name / name[:20].replace(" ", "_")
                register_files(root / "landmarks_ct.fcsv", lm, rec / "fuse/recon.stl", rec / "fuse/cameras.fcsv", out,
                               pct=cts[spec], cameras_json=rec / "sfm/cameras.json", **opts)
                q = recon_qc(rec / "sfm", rec / "nerf", rec / "fuse", root / "truth", interval=interval, side=side,
                             register_dir=out, landmarks_ct=root / "landmarks_ct.fcsv")
                tre[name].append(q["registration"]["tre_mean_mm"])
                disp[name].append(q["registration"]["surface_displacement_mm"]["mean"])
        seconds = t()
    base = float(np.mean(tre["landmarks only"]))
    rows = []
    for name in VARIANTS:
        v = np.array(tre[name])
        rows.append(row(f"true TRE, {name}", round(float(v.mean()), 3), "mm", target=1.0,
                        baseline=round(base, 3) if name != "landmarks only" else None,
                        note=f"± {v.std(ddof=1) if len(v) > 1 else 0:.2f}, median {np.median(v):.2f}, max "
                             f"{v.max():.2f} mm; better than landmarks alone in "
                             f"{int(np.sum(v < np.array(tre['landmarks only'])))}/{len(v)} cases; surface "
                             f"displacement {np.mean(disp[name]):.2f} mm"))
    rows.append(row("cases", len(cases), "", note=f"{', '.join(sorted({c.parts[-3] for c in cases}))}; {seconds:.0f} s"))
    write("registration", rows)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
