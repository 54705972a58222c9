"""Rule study_figures: the summary and stratified figures of the study from the tidy metrics table."""
from vict.workflow import log_to

log_to(snakemake.log[0])  # noqa: F821 - injected by Snakemake

from vict.report.study_figures import write_study_figures  # noqa: E402

inp, out = snakemake.input, snakemake.output  # noqa: F821
write_study_figures(inp.metrics, summary=[out.summary_png, out.summary_pdf],
                    stratified=[out.stratified_png, out.stratified_pdf])
