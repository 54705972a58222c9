"""Rules comparison_figure, update_figure, recon_qc_figure: the figures of one case."""
from vict.workflow import log_to

log_to(snakemake.log[0])  # noqa: F821 - injected by Snakemake

from pathlib import Path  # noqa: E402

from vict.report.case_figures import comparison_figure, recon_qc_figure, update_rays_figure  # noqa: E402

inp, out, wc, p = snakemake.input, snakemake.output[0], snakemake.wildcards, snakemake.params  # noqa: F821
rule = snakemake.rule  # noqa: F821
if rule == "comparison_figure":
    comparison_figure(inp.pct, inp.vict, inp.gt, inp.removed,
                      {s: Path(inp.side_mrec) / f"mrec_{s}.nrrd" for s in p.sides}, out,
                      metrics_jsons=dict(zip(p.sides, inp.metrics)), ct_registration=inp.ct_registration,
                      truth_dir=inp.truth[0] if inp.truth else None,
                      specimen=wc.specimen, interval=wc.interval,
                      window=p.window, tau_hu=p.tau_hu, roi_margin_mm=p.roi_margin_mm,
                      pct_series_uid=p.pct_series, gt_series_uid=p.gt_series)
elif rule == "update_figure":
    update_rays_figure(inp.source, inp.removed, inp.mrec, dict(zip(p.sides, inp.registered)), out,
                       update_options=p.update_options, specimen=wc.specimen, interval=wc.interval,
                       source_label=p.source_label, window=p.window,
                       source_series_uid=p.source_series, rays=inp.rays)
else:
    recon_qc_figure(inp.nerf, inp.sfm, inp.register, out, specimen=wc.specimen, interval=wc.interval,
                    side=wc.side)
