"""Rule specimen_figures: CT slices and a montage of video frames of one specimen."""
from vict.workflow import log_to

log_to(snakemake.log[0])  # noqa: F821 - injected by Snakemake

from pathlib import Path  # noqa: E402

from vict.report.figures import ct_slices_figure, resection_focus, video_montage_figure  # noqa: E402

inp, out, par = snakemake.input, snakemake.output, snakemake.params  # noqa: F821
focus = resection_focus(Path(inp.pct).parent / "truth")  # synthetic specimens: through the operated side
ct_slices_figure(inp.pct, list(inp.cts), out.slices, specimen=par.specimen, window=par.window,
                 pct_series_uid=par.pct_series, ct_series_uids=par.ct_series, focus_lps=focus)
video_montage_figure(list(inp.videos), out.montage, specimen=par.specimen, n_frames=par.montage_frames)
