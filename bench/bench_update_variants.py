"""Benchmark (ablation): the update rule's variants on the study's own reconstructions.

Takes the registered reconstructions `make study` produced (results/register/) and redoes only the
update and the evaluation, in a scratch folder, for each variant of the rule against the study's
configuration: the paper's single-origin rays instead of the occlusion-aware camera rays, every
interval from the pCT instead of the sequential chain, 0.5 mm of M_rec dilation, and the confidence of the
carving (issue 12 item 3): how many cameras must agree (``min_views``) against how far rays stop short of
the surface (``margin_rel``). Each variant is scored as the study is (each side's ROI is its own M_rec
dilated by 3 mm, so ROIs differ between variants; the interval CT registered to the pCT by the study's
register_ct rule); the static pCT in the same ROIs is the baseline. The resection metrics are also given
for each half of the specimens, so that a setting chosen on all of them can be seen to hold on either half.
Usage: ``python bench/bench_update_variants.py [SPECIMEN ...]`` (default: every specimen with results; the
results folder is $VICT_RESULTS, default results/; ``VICT_VARIANTS=a,b`` runs only the variants whose name
holds one of those words). Writes bench/results/update_variants.json and update_variants.md.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).parents[1]))

from common import row, timer, write  # noqa: E402

from vict.evaluate import evaluate_files  # noqa: E402
from vict.update import update_ct_files  # noqa: E402

RESULTS = Path(os.environ.get("VICT_RESULTS", "results"))
INTERVALS = ("maxillary", "ethmoid", "complete")


def _run(spec: str, options: dict, chain: str, scratch: Path) -> list[dict]:
    """Update + evaluate every interval and side of one specimen (free space from the NeRF's depth maps, as the
    study, or with ``free_space="mesh"`` from rays cast on the registered meshes); the metrics dicts."""
    root = RESULTS / "specimens" / spec
    out, prev = [], None
    for interval in INTERVALS:
        regs = [RESULTS / "register" / spec / f"{interval}_{side}" for side in "LR"]
        if not all((r / "registered.stl").exists() for r in regs):
            continue
        src = prev if (chain == "sequential" and prev is not None) else root / "pct"
        case = scratch / spec / interval
        (case / "mrec_sides").mkdir(parents=True, exist_ok=True)
        update_ct_files(src, case / "vict", meshes=[r / "registered.stl" for r in regs],
                        cameras=[r / "registered_cameras.fcsv" for r in regs], mrec_path=case / "mrec.nrrd",
                        removed_path=case / "removed.nrrd",
                        side_mrec_paths=[case / "mrec_sides" / f"mrec_{s}.nrrd" for s in "LR"],
                        depths=None if options.get("free_space") == "mesh" else  # given: older runs recorded none
                        [RESULTS / "recon" / spec / f"{interval}_{s}" / "nerf" / "depth.npz" for s in "LR"], **options)
        prev = case / "vict"
        ct_reg = RESULTS / "register_ct" / spec / f"{interval}.json"
        for side in "LR":
            m = evaluate_files(case / "vict", root / f"ct_{interval}", root / "pct",
                               case / "mrec_sides" / f"mrec_{side}.nrrd", case / f"metrics_{side}.json",
                               specimen=spec, interval=interval, side=side,
                               rescan_truth_json=root / "truth" / f"rescan_{interval}.json", threads=2,
                               truth_dir=root / "truth", ct_registration_json=ct_reg if ct_reg.is_file() else None)
            out.append(m)
    return out


def _summary(ms: list[dict], key: str, method: str) -> tuple[float, float]:
    v = np.array([m[method].get(key) for m in ms if m[method].get(key) is not None], float)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return float("nan"), 0.0
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0


def main(specimens: list[str]) -> int:
    cfg = yaml.safe_load(Path("config/config.yaml").read_text())
    base = {k: v for k, v in cfg["update"].items() if k != "chain"}
    base["occlusion_pixels"] = tuple(base["occlusion_pixels"])
    specimens = specimens or sorted(p.name for p in (RESULTS / "register").iterdir() if p.is_dir())
    chain = cfg["update"]["chain"]
    variants = {
        "study config": (base, chain),
        "paper mode (one origin, rays to every vertex)": ({**base, "mode": "paper"}, chain),
        "every interval from the pCT": (base, "from_pct" if chain == "sequential" else "sequential"),
        "dilation 0.5 mm": ({**base, "dilation_mm": 0.5}, chain),
        "rays cast on the meshes, min views 8, margin 0.05 (the study before 2026-12-25)":
            ({**base, "min_views": 8, "margin_rel": 0.05, "free_space": "mesh"}, chain),
    }
    # Confidence (issue 12 item 3): cameras that must agree against a margin that grows with the depth.
    for views in (4, 5, 6, 7, 8, 10):
        for rel in (0.0, 0.05):
            if (views, rel) != (base["min_views"], base["margin_rel"]):
                variants[f"min views {views}, margin {rel:g}"] = ({**base, "min_views": views, "margin_rel": rel}, chain)
    only = os.environ.get("VICT_VARIANTS")
    if only:
        variants = {k: v for k, v in variants.items() if any(w in k for w in only.split(","))}
    rows, table = [], []
    halves = (specimens[: (len(specimens) + 1) // 2], specimens[(len(specimens) + 1) // 2:])
    with tempfile.TemporaryDirectory() as tmp:
        for k, (name, (options, chain)) in enumerate(variants.items()):
            with timer() as t:
                ms = [m for spec in specimens for m in _run(spec, options, chain, Path(tmp) / f"variant{k:02d}")]
            if not ms:
                print("no registered reconstructions under results/register: run the study first", file=sys.stderr)
                return 2
            d, ds = _summary(ms, "dsc", "viCT")
            sd, sds = _summary(ms, "dsc", "static_pCT")
            h, hs = _summary(ms, "hd95_mm", "viCT")
            sh, _ = _summary(ms, "hd95_mm", "static_pCT")
            better = sum(m["viCT"]["dsc"] > m["static_pCT"]["dsc"] for m in ms)
            res = {k: _summary(ms, k, "viCT")[0] for k in ("removed_dsc", "removed_precision", "removed_recall",
                                                          "false_air_deep_ml", "false_air_protected_ml")}
            rows.append(row(f"{name}: DSC (chain {chain}, mode {options['mode']})", round(d, 4), "",
                            note=f"± {ds:.3f}; static pCT in the same ROIs {sd:.4f} ± {sds:.3f}; viCT better in "
                                 f"{better}/{len(ms)} cases; HD95 {h:.2f} ± {hs:.2f} mm (static {sh:.2f}); "
                                 f"{len(ms)} cases of {', '.join(specimens)}; {t():.0f} s; removal DSC "
                                 f"{res['removed_dsc']:.3f}, precision {res['removed_precision']:.3f}, recall "
                                 f"{res['removed_recall']:.3f}, false air > 0.5 mm {res['false_air_deep_ml']:.3f} mL, "
                                 f"protected {res['false_air_protected_ml']:.3f} mL"))
            half = [[m for m in ms if m["specimen"] in h] for h in halves]
            table.append(f"| {name} | {len(ms)} | {d:.3f} | {h:.2f} | {res['removed_dsc']:.3f} | "
                         f"{res['removed_precision']:.3f} | {res['removed_recall']:.3f} | "
                         f"{res['false_air_deep_ml']:.3f} | {res['false_air_protected_ml']:.3f} | "
                         + " | ".join("/".join(f"{_summary(hm, key, 'viCT')[0]:.3f}" for key in
                                              ("removed_dsc", "removed_precision", "removed_recall")) if hm else ""
                                      for hm in half) + " |")
    write("update_variants", rows)
    head = ("| variant | cases | ROI DSC | HD95 (mm) | removal DSC | removal precision | removal recall | "
            "false air > 0.5 mm (mL a side) | protected false air (mL) | "
            + " | ".join(f"{', '.join(h)}: removal DSC / precision / recall" for h in halves) + " |")
    (Path(__file__).parent / "results" / "update_variants.md").write_text(
        f"Update variants on the registered reconstructions of {RESULTS} (`python bench/bench_update_variants.py`); "
        f"means over cases (specimen x interval x side); the study config: min_views {base['min_views']}, "
        f"margin_rel {base['margin_rel']:g}.\n\n{head}\n|" + "---|" * (9 + len(halves)) + "\n"
        + "\n".join(table) + "\n")
    print(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
