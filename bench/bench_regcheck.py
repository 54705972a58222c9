"""Benchmark: how well the registration checks (vict.regcheck) tell a right registration from a wrong one.

On a study's registered cases (default: results/), the camera check of every case as registered, and of its
cameras shifted by 20 mm along each axis (6 wrong registrations a case). A check that passes every correct
case and refuses every shifted one would be perfect; the airway's connected air makes that impossible for
cameras alone, and the table says how far from it the check is.

Usage: ``python bench/bench_regcheck.py [--results results]``; writes bench/results/regcheck.json.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from common import row, write  # noqa: E402


def main() -> None:
    from vict.io import read_ct, read_fcsv
    from vict.regcheck import camera_check

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--results", default="results")
    args = ap.parse_args()
    root = Path(args.results)
    cts, rows = {}, []
    correct = shifted = n = 0
    for case in sorted((root / "register").glob("*/*_*")):
        spec = case.parent.name
        if spec not in cts:
            cts[spec] = read_ct(root / "specimens" / spec / "pct")
        fcsv = read_fcsv(case / "registered_cameras.fcsv")
        cams = fcsv.points_lps[[lab != "origin" for lab in fcsv.labels]]
        report = camera_check(cams, cts[spec])
        correct += report["passed"]
        n += 1
        for axis, step in itertools.product(range(3), (-20.0, 20.0)):
            shift = np.zeros(3)
            shift[axis] = step
            shifted += camera_check(cams + shift, cts[spec])["passed"]
    if not n:
        raise SystemExit(f"no registered cases under {root / 'register'}; run the study first")
    rows.append(row("correct registrations passed", correct, f"of {n}", target=n,
                    note="the camera check, as the study registered them"))
    rows.append(row("registrations shifted by 20 mm passed", shifted, f"of {6 * n}", target=0,
                    note="cameras moved along +-x, +-y, +-z; connected airway air lets most pass"))
    write("regcheck", rows)
    for r in rows:
        print(f"{r['metric']}: {r['value']} {r['unit']}")


if __name__ == "__main__":
    main()
