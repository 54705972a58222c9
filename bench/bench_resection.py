"""Benchmark: what the viCT removed against what the surgery removed, on a study's outputs (issue 12 item 1).

For every case (specimen x interval x side) with a ``metrics/<specimen>/<interval>_<side>.json`` under a
results directory, this recomputes the resection metrics of :func:`vict.evaluate.evaluate_case` (docs/design.md
§7: removal precision, recall and DSC, false air, deep false air, missed tissue, false air on protected
structures) for the viCT and for the unchanged pCT, from the files the study wrote: the pCT, the viCT and the
interval CT, resampled into the pCT's grid with the registration the evaluation stored (no new
registration). It also checks that the ROI DSC it gets equals the stored one (the same inputs).

Synthetic specimens also get the same metrics against the simulator's truth in place of the interval CT's
thresholded HU (:func:`against_truth`: truly removed = ``truth/resection_<interval>_<side>.nrrd``, false air
measured against the noise-free air fraction ``truth/air_<interval>.nrrd``), as issue 12 measured them; the
difference shows how much of the CT-based numbers is the two CTs' noise and partial volume at walls that did
not change.

Writes ``bench/results/resection.json`` (per case, mean ± SD over the cases per side, and per interval with both
sides pooled as the issue measured them) and ``bench/results/resection.md``.

Usage: ``python bench/bench_resection.py [--results DIR] [--out DIR]`` (default: this checkout's results/).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

from common import RESULTS, machine, row  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
KEYS = ("removed_precision", "removed_recall", "removed_dsc", "removed_ml", "truly_removed_ml", "false_air_ml",
        "false_air_deep_ml", "missed_ml", "false_air_protected_ml")
METHODS = ("viCT", "static_pCT")
#: Issue 12's targets for item 3, per interval (both sides together).
TARGETS = {"removed_precision": ">= 0.8", "removed_dsc": ">= 0.75", "false_air_deep_ml": "< 0.2",
           "false_air_protected_ml": "0"}

log = logging.getLogger("bench_resection")


def _resolve(path: str, results: Path) -> Path:
    """A path the evaluation recorded: absolute, relative to the study's working directory, or to results/."""
    p = Path(path)
    if p.is_absolute():
        return p
    for base in (results.parent, REPO):
        if (base / p).exists():
            return base / p
    return results.parent / p


def case_metrics(metrics_json: Path, results: Path) -> dict:
    """Resection metrics of one case from the files its metrics.json names (vict.evaluate.evaluate_case)."""
    from vict.ctreg import resample_to
    from vict.evaluate import evaluate_case
    from vict.io import CT, read_ct, read_image
    from vict.simulate.specimen import read_protected

    t0 = time.perf_counter()
    rec = json.loads(metrics_json.read_text())
    inp, settings = rec["inputs"], rec["settings"]
    tau = float(settings["tau_hu"])
    pct, vict = read_ct(_resolve(inp["pct"], results)), read_ct(_resolve(inp["vict"], results))
    gt_raw = read_ct(_resolve(inp["gt"], results))
    T = np.asarray(rec["ct_registration"]["T_interval_from_pct"], float)
    gt = resample_to(gt_raw, pct, T)
    ones = CT(hu=np.ones(gt_raw.hu.shape, np.uint8), spacing=gt_raw.spacing, origin=gt_raw.origin,
              direction=gt_raw.direction)
    valid = resample_to(ones, pct, T, default_hu=0, interpolation="nearest").hu > 0
    m_rec = read_image(_resolve(inp["m_rec"], results)).hu != 0
    truth = results / "specimens" / rec["specimen"] / "truth"
    labels = read_protected(truth, like=pct) if truth.is_dir() else None
    protected = None if labels is None else labels > 0
    out = evaluate_case(vict, gt, m_rec, pct=pct, tau_hu=tau, roi_margin_mm=float(settings["roi_margin_mm"]),
                        valid=valid, side=rec["side"], protected=protected)
    case = {"specimen": rec["specimen"], "interval": rec["interval"], "side": rec["side"],
            "synthetic": protected is not None, "roi_dsc_stored": rec["viCT"]["dsc"], "roi_dsc": out["viCT"]["dsc"],
            "region": out["resection_region"]["counted"],
            # the voxels both removed: the removed ones that are not interval tissue (false air)
            **{m: {**{k: out[m][k] for k in KEYS}, "both_ml": out[m]["removed_ml"] - out[m]["false_air_ml"]}
               for m in METHODS}}
    if labels is not None:  # where the viCT's air on protected structures lies
        from vict.evaluate import side_region
        from vict.simulate.phantom import PROTECTED

        carved = (pct.hu > tau) & (vict.hu <= tau) & side_region(pct, rec["side"])[0]
        ml = float(np.prod(pct.spacing)) / 1000.0
        case["false_air_protected_ml_by_structure"] = {
            name: int((carved & (labels == k)).sum()) * ml for k, name in enumerate(PROTECTED, start=1)}
    air_truth = truth / f"air_{rec['interval']}.nrrd"
    if air_truth.is_file():
        from vict.evaluate import side_region

        region, _ = side_region(pct, rec["side"])
        resected = np.zeros(pct.hu.shape, bool)
        for side in ("L", "R"):  # each side's cumulative resection; the region picks this side's half
            resected |= read_image(truth / f"resection_{rec['interval']}_{side}.nrrd").hu > 0
        interval_air = read_image(air_truth).hu >= 128  # noise-free air fraction (0-255) of one half or more
        spacing = tuple(float(v) for v in pct.spacing[::-1])
        for m, pred in (("viCT", vict.hu > tau), ("static_pCT", pct.hu > tau)):
            case[f"{m}_vs_truth"] = against_truth(pct.hu > tau, pred, resected, interval_air, spacing,
                                                  region=region, protected=protected)
    case["time_s"] = round(time.perf_counter() - t0, 2)
    log.info("%s %s %s: %s", case["specimen"], case["interval"], case["side"],
             {k: round(v, 3) for k, v in case["viCT"].items()})
    return case


def against_truth(pct_tissue, pred_tissue, resected, interval_air, spacing, *, region, protected) -> dict:
    """The resection metrics with the simulator's truth in place of the interval CT (synthetic specimens).

    Truly removed = the simulator's resection masks (tissue before, air after, by noise-free air fractions);
    false air = removed by the prediction where the noise-free interval is not air; its depth is measured to
    that noise-free air. As :func:`vict.metrics.resection_metrics` otherwise.
    """
    from scipy import ndimage

    removed = pct_tissue & ~pred_tissue & region
    true = resected & region
    false_air = removed & ~interval_air
    depth = ndimage.distance_transform_edt(~interval_air, sampling=spacing)
    ml = float(np.prod(spacing)) / 1000.0
    n_pred, n_true, n_both = int(removed.sum()), int(true.sum()), int((removed & true).sum())
    return {"removed_precision": n_both / n_pred if n_pred else math.nan,
            "removed_recall": n_both / n_true if n_true else math.nan,
            "removed_dsc": 2 * n_both / (n_pred + n_true) if n_pred + n_true else 1.0,
            "removed_ml": n_pred * ml, "truly_removed_ml": n_true * ml, "false_air_ml": int(false_air.sum()) * ml,
            "false_air_deep_ml": int((false_air & (depth > 0.5)).sum()) * ml,
            "missed_ml": int((true & pred_tissue).sum()) * ml, "both_ml": n_both * ml,
            "false_air_protected_ml": int((removed & protected).sum()) * ml}


def _mean_sd(values) -> tuple[float, float, int]:
    v = np.array([x for x in values if x is not None and math.isfinite(x)], float)
    if not v.size:
        return math.nan, math.nan, 0
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else math.nan, int(v.size)


def pooled_by_interval(cases: list[dict], key: str) -> list[dict]:
    """Both sides of each specimen x interval together: volumes summed, fractions from the summed volumes."""
    groups: dict[tuple, list[dict]] = {}
    for c in cases:
        if key in c:
            groups.setdefault((c["specimen"], c["interval"]), []).append(c[key])
    out = []
    for (s, i), parts in groups.items():
        tot = {k: sum(p[k] for p in parts) for k in ("removed_ml", "truly_removed_ml", "false_air_ml",
                                                      "false_air_deep_ml", "missed_ml", "both_ml")}
        prot = [p["false_air_protected_ml"] for p in parts]
        both = tot["both_ml"]
        out.append({"specimen": s, "interval": i, "sides": len(parts), **tot,
                    "false_air_protected_ml": sum(prot) if all(math.isfinite(x) for x in prot) else math.nan,
                    "removed_precision": both / tot["removed_ml"] if tot["removed_ml"] else math.nan,
                    "removed_recall": both / tot["truly_removed_ml"] if tot["truly_removed_ml"] else math.nan,
                    "removed_dsc": (2 * both / (tot["removed_ml"] + tot["truly_removed_ml"])
                                    if tot["removed_ml"] + tot["truly_removed_ml"] else 1.0)})
    return out


def _cell(mean, sd, n, digits=3) -> str:
    if not n:
        return "undefined"
    return f"{mean:.{digits}f}" + (f" ± {sd:.{digits}f}" if math.isfinite(sd) else "")


def summarise(cases: list[dict]) -> dict:
    """Mean, SD and n per metric for each method and truth, per side and per interval (both sides pooled)."""
    out = {}
    for key in (*METHODS, *(f"{m}_vs_truth" for m in METHODS)):
        rows = [c[key] for c in cases if key in c]
        if not rows:
            continue
        pooled = pooled_by_interval(cases, key)
        out[key] = {"per_side": {k: dict(zip(("mean", "sd", "n"), _mean_sd(r[k] for r in rows))) for k in KEYS},
                    "per_interval": {k: dict(zip(("mean", "sd", "n"), _mean_sd(r[k] for r in pooled))) for k in KEYS},
                    "per_interval_max": {k: max((r[k] for r in pooled if math.isfinite(r[k])), default=None)
                                         for k in KEYS},
                    "intervals": pooled}
    return out


def markdown(summary: dict, cases: list[dict]) -> str:
    n_cases, n_int = len(cases), len({(c["specimen"], c["interval"]) for c in cases})
    specs = sorted({c["specimen"] for c in cases})
    cols = [k for k in ("viCT", "static_pCT", "viCT_vs_truth", "static_pCT_vs_truth") if k in summary]
    names = {"viCT": "viCT", "static_pCT": "static pCT", "viCT_vs_truth": "viCT vs simulator truth",
             "static_pCT_vs_truth": "static pCT vs simulator truth"}
    lines = [f"Resection metrics of {', '.join(specs)}: {n_cases} cases (specimen x interval x side), "
             f"{n_int} intervals. Each side counts over its half of the head (split at the pCT's sagittal "
             "midline) inside the interval CT's field of view; mean ± SD over the cases.", ""]
    for scope, title in (("per_side", f"per side ({n_cases} cases)"),
                         ("per_interval", f"per interval, both sides pooled ({n_int} intervals)")):
        lines += [f"### {title}", "", "| metric | " + " | ".join(names[c] for c in cols) + " | target (issue 12) |",
                  "|---|" + "---|" * (len(cols) + 1)]
        for k in KEYS:
            cells = [_cell(**summary[c][scope][k]) for c in cols]
            lines.append(f"| {k} | " + " | ".join(cells) + f" | {TARGETS.get(k, '') if scope == 'per_interval' else ''} |")
        lines.append("")
    lines += ["### per case (viCT; CT-based)", "",
              "| case | " + " | ".join(KEYS) + " | protected false air by structure (mL) |",
              "|---|" + "---|" * (len(KEYS) + 1)]
    for c in cases:
        by = c.get("false_air_protected_ml_by_structure", {})
        lines.append(f"| {c['specimen']} {c['interval']} {c['side']} | "
                     + " | ".join("–" if not math.isfinite(c["viCT"][k]) else f"{c['viCT'][k]:.3f}" for k in KEYS)
                     + " | " + (", ".join(f"{n} {v:.4f}" for n, v in by.items() if v) or "–") + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=Path, default=REPO / "results", help="a study's results directory")
    ap.add_argument("--out", type=Path, default=RESULTS, help="where resection.json and resection.md go")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    logging.getLogger("vict").setLevel(logging.WARNING)
    files = sorted((args.results / "metrics").glob("*/*_[LR].json"))
    if not files:
        print(f"{args.results}/metrics: no metrics.json of any case; run the study first", file=sys.stderr)
        return 1
    t0 = time.perf_counter()
    cases = [case_metrics(f, args.results) for f in files]
    summary = summarise(cases)
    worst_dsc_gap = max(abs(c["roi_dsc"] - c["roi_dsc_stored"]) for c in cases)
    rows = []
    for key, label in (("viCT", "viCT"), ("static_pCT", "static pCT")):
        for k in KEYS:
            for scope in ("per_side", "per_interval"):
                s = summary[key][scope][k]
                note = (f"mean over {s['n']} {'cases' if scope == 'per_side' else 'intervals'}"
                        + (f", SD {s['sd']:.3g}" if math.isfinite(s["sd"]) else "")
                        + ("; undefined: removes nothing" if not s["n"] else ""))
                rows.append(row(f"{label} {k} ({scope.replace('_', ' ')})", None if not s["n"] else round(s["mean"], 4),
                                "mL" if k.endswith("_ml") else "",
                                target=TARGETS.get(k) if key == "viCT" and scope == "per_interval" else None, note=note))
    args.out.mkdir(parents=True, exist_ok=True)
    record = {"benchmark": "resection", "machine": machine(), "rows": rows, "results": str(args.results),
              "roi_dsc_max_abs_diff_vs_stored": worst_dsc_gap, "summary": summary, "cases": cases,
              "wall_s": round(time.perf_counter() - t0, 1)}
    from vict.metrics import metrics_json

    (args.out / "resection.json").write_text(json.dumps(metrics_json(record), indent=2))  # NaN -> null
    md = markdown(summary, cases) + f"\nROI DSC recomputed vs stored: max |difference| {worst_dsc_gap:.2g}.\n"
    (args.out / "resection.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
