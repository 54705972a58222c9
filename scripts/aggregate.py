"""Rules aggregate_metrics and runtime_table: the study's tables from every case's metrics and benchmarks."""
from vict.workflow import log_to

log_to(snakemake.log[0])  # noqa: F821 - injected by Snakemake

from vict.report.tables import write_runtime_table, write_study_tables  # noqa: E402

inp, out = snakemake.input, snakemake.output  # noqa: F821
if snakemake.rule == "runtime_table":  # noqa: F821
    write_runtime_table(list(inp.benchmarks), list(out))
else:
    write_study_tables(list(inp.metrics), metrics=out.metrics,
                       summary_paths=[out.summary_csv, out.summary_md, out.summary_tex],
                       per_specimen_paths=[out.per_specimen_csv, out.per_specimen_md, out.per_specimen_tex],
                       stratified_paths=[out.stratified_csv, out.stratified_md, out.stratified_tex])
