"""Rule register_interval_ct: the interval CT registered to the pCT, once per specimen and interval."""
from pathlib import Path

from vict.workflow import log_to

log_to(snakemake.log[0])

from vict.ctreg import register_ct_files

inp, wc, p = snakemake.input, snakemake.wildcards, snakemake.params
truth = Path(inp.truth[0]) / f"rescan_{wc.interval}.json" if inp.truth else None  # synthetic specimens
register_ct_files(inp.pct, inp.gt, snakemake.output[0], pct_series_uid=p.pct_series, interval_series_uid=p.gt_series,
                  rescan_truth_json=truth, threads=snakemake.threads)
