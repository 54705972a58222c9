"""Rule evaluate: viCT and static pCT against the interval CT in one side's ROI."""
from pathlib import Path

from vict.workflow import log_to

log_to(snakemake.log[0])  # noqa: F821 - injected by Snakemake

from vict.evaluate import evaluate_files  # noqa: E402

inp, wc, p = snakemake.input, snakemake.wildcards, snakemake.params  # noqa: F821
truth_dir = Path(inp.truth[0]) if inp.truth else None  # synthetic specimens only
truth = truth_dir / f"rescan_{wc.interval}.json" if truth_dir else None
evaluate_files(inp.vict, inp.gt, inp.pct, Path(inp.side_mrec) / f"mrec_{wc.side}.nrrd", snakemake.output[0],  # noqa: F821
               specimen=wc.specimen, interval=wc.interval, side=wc.side, rescan_truth_json=truth, truth_dir=truth_dir,
               tau_hu=p.tau_hu, roi_margin_mm=p.roi_margin_mm, threads=snakemake.threads,  # noqa: F821
               gt_series_uid=p.gt_series, pct_series_uid=p.pct_series,
               ct_registration_json=inp.ct_registration)  # one registration per interval, for both sides
