"""Rule case_summary: one row per case (registration, update, reconstruction, time), with or without CT."""
from pathlib import Path

from vict.workflow import log_to

log_to(snakemake.log[0])  # noqa: F821 - injected by Snakemake

from vict.report.cases import CaseFiles, case_summary, write_case_summary  # noqa: E402

inp, out, p = snakemake.input, snakemake.output, snakemake.params  # noqa: F821
given = {str(Path(x)) for x in [*inp.sfm, *inp.fuse, *inp.register, *inp.removed, *inp.benchmarks]}


def made(path):
    """``path`` when the rule got it as an input (a case waiting for landmarks has no registration)."""
    return Path(path) if path is not None and str(Path(path)) in given else None


cases = []
for row in p.cases:
    bench = {step: made(path) for step, path in row["benchmarks"].items()}
    removed = made(row["update"])
    cases.append(CaseFiles(*row["case"], sfm=made(row["sfm"]), fuse=made(row["fuse"]),
                           register=made(row["register"]), update=removed.parent if removed else None,
                           benchmarks={k: v for k, v in bench.items() if v is not None}))
write_case_summary(case_summary(cases), out.csv, out.md)
