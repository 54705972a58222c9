"""Benchmark: SfM on every case of a finished study, against the simulator's true cameras.

Reruns the sfm stage (:func:`vict.recon.sfm.run_sfm_on_frames`) on each case's frames as the study
wrote them (``results/recon/<specimen>/<interval>_<side>/frames``, the specimen's intrinsics.json)
with the checkout's defaults, without the global mapper (``no_global``: the incremental seeds alone)
and with one incremental mapper seed only (COLMAP's plain pipeline), and scores each against ``results/specimens/<specimen>/truth/cameras_<interval>_<side>.json``
after the similarity that best ties centres and orientations (:func:`vict.qc.align_to_truth`):
mean rotation error, centre RMS error as % of the path, frames registered, wall time. A case
counts as broken when its mean rotation error exceeds 5 degrees.

Usage: ``python bench/bench_sfm_study.py --results /path/to/study/results [--cases synth01/complete_R,...]
[--variants default,no_global,one_seed] [--name sfm_study]``. Per-case rows go to bench/results/<name>.md.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from common import RESULTS, row, write  # noqa: E402

VARIANTS = {"default": {}, "no_global": {"global_mapper": False}, "one_seed": {"mapper_seeds": 1, "global_mapper": False}}
BROKEN_DEG = 5.0


def study_cases(results: Path) -> list[tuple[str, str, str]]:
    """Every (specimen, interval, side) with frames and true cameras in ``results``."""
    cases = []
    for frames in sorted(results.glob("recon/*/*_*/frames")):
        specimen, case = frames.parent.parent.name, frames.parent.name
        interval, side = case.rsplit("_", 1)
        if (results / f"specimens/{specimen}/truth/cameras_{interval}_{side}.json").is_file():
            cases.append((specimen, interval, side))
    return cases


def score(sfm_dir: Path, truth_dir: Path, interval: str, side: str) -> tuple[float, float]:
    """(mean rotation error in degrees, centre RMS as % of the true path) after the pose alignment."""
    from vict.geometry import camera_centres
    from vict.qc import align_to_truth, rotation_errors_deg

    _, P_est, P_true, (_, R, _, res) = align_to_truth(sfm_dir, truth_dir, interval, side)
    c = camera_centres(P_true)
    path = float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum())
    rot = rotation_errors_deg(P_est[:, :3, :3], P_true[:, :3, :3], R)
    return float(rot.mean()), float(100 * np.sqrt(np.mean(res ** 2)) / max(path, 1e-9))


def main() -> None:
    from vict.recon.sfm import run_sfm_on_frames

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", type=Path, required=True, help="a finished study's results/ folder")
    parser.add_argument("--cases", default="", help="specimen/interval_side,... (default: every case)")
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--name", default="sfm_study")
    args = parser.parse_args()
    cases = study_cases(args.results)
    if args.cases:
        wanted = set(args.cases.split(","))
        cases = [c for c in cases if f"{c[0]}/{c[1]}_{c[2]}" in wanted]
    variants = args.variants.split(",")
    per_case = {v: [] for v in variants}
    lines = ["| case | " + " | ".join(f"{v} rot deg | {v} centres % | {v} frames | {v} s" for v in variants) + " |",
             "|---|" + "---|" * (4 * len(variants))]
    for specimen, interval, side in cases:
        frames = args.results / f"recon/{specimen}/{interval}_{side}/frames"
        truth = args.results / f"specimens/{specimen}/truth"
        cells = []
        for v in variants:
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                try:
                    rep = run_sfm_on_frames(frames, Path(tmp) / "sfm", intrinsics_path=args.results
                                            / f"specimens/{specimen}/intrinsics.json", **VARIANTS[v])
                    rot, centres = score(Path(tmp) / "sfm", truth, interval, side)
                    reg = f"{rep['registered']}/{rep['total']}"
                except Exception as exc:  # a failed SfM is a result of the benchmark, not its end
                    print(f"{specimen} {interval} {side} {v}: failed ({exc})", file=sys.stderr)
                    rot, centres, reg = float("nan"), float("nan"), "failed"
                wall = time.perf_counter() - t0
            per_case[v].append((rot, centres, wall))
            cells.append(f"{rot:.2f} | {centres:.2f} | {reg} | {wall:.0f}")
            print(f"{specimen} {interval} {side} {v}: rot {rot:.2f} deg, centres {centres:.2f}% of the path, "
                  f"{reg} frames, {wall:.0f} s", flush=True)
        lines.append(f"| {specimen} {interval} {side} | " + " | ".join(cells) + " |")
    rows = []
    for v in variants:
        rot = np.array([r for r, _, _ in per_case[v]])
        cen = np.array([c for _, c, _ in per_case[v]])
        wall = np.array([w for _, _, w in per_case[v]])
        broken = int(np.sum(~(rot <= BROKEN_DEG)))  # NaN (failed) counts as broken
        note = f"{VARIANTS[v] or 'checkout defaults'}; {len(rot)} cases of {args.results}"
        rows += [
            row(f"{v}: broken models (rotation > {BROKEN_DEG:g} deg or failed)", broken, f"of {len(rot)}", target=0,
                note=note),
            row(f"{v}: rotation error, median over cases", round(float(np.nanmedian(rot)), 3), "deg"),
            row(f"{v}: rotation error, mean over cases", round(float(np.nanmean(rot)), 3), "deg"),
            row(f"{v}: centre RMS / path, median over cases", round(float(np.nanmedian(cen)), 3), "%", target=1.0),
            row(f"{v}: SfM wall, median", round(float(np.median(wall)), 1), "s"),
        ]
    if "default" in per_case and "one_seed" in per_case:
        ratio = np.median([a[2] for a in per_case["default"]]) / np.median([b[2] for b in per_case["one_seed"]])
        rows.append(row("SfM wall, default / one seed (median)", round(float(ratio), 2), "x",
                        note="the price of the extra mappers, same run"))
    write(args.name, rows)
    (RESULTS / f"{args.name}.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
