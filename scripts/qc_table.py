"""Rule qc_table: every synthetic case's reconstruction QC in one table, and its summary."""
from vict.workflow import log_to

log_to(snakemake.log[0])  # noqa: F821 - injected by Snakemake

from vict.report.qc_table import write_qc_tables  # noqa: E402

out = snakemake.output  # noqa: F821
write_qc_tables(list(snakemake.input), csv=out.csv, summary_csv=out.summary_csv,  # noqa: F821
                summary_md=out.summary_md)
