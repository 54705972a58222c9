"""Rule case_summary: one row per case (registration, update, reconstruction, time), with or without CT."""
from pathlib import Path

from vict.workflow import log_to

log_to(snakemake.log[0])  # noqa: F821 - injected by Snakemake

from vict.report.cases import CaseFiles, case_summary, write_case_summary  # noqa: E402

inp, out, p = snakemake.input, snakemake.output, snakemake.params  # noqa: F821
given = {str(Path(x)) for x in [*inp.sfm, *inp.fuse, *inp.register, *inp.removed, *inp.benchmarks]}


def made(path):
    """``path`` when the rule got it as an input (a case waiting for landmarks has no registration)."""
    return Path(path) if str(Path(path)) in given else None


cases = []
for s, i, side in p.cases:
    bench = {step: made(f"{p.results}/benchmarks/{step}/{s}_{i}_{side}.tsv") for step in ("frames", "sfm", "nerf", "fuse")}
    bench["update"] = made(f"{p.results}/benchmarks/update/{s}_{i}.tsv")
    removed = made(f"{p.results}/update/{s}/{i}/removed.nrrd")
    cases.append(CaseFiles(s, i, side, sfm=made(f"{p.results}/recon/{s}/{i}_{side}/sfm"),
                           fuse=made(f"{p.results}/recon/{s}/{i}_{side}/fuse"),
                           register=made(f"{p.results}/register/{s}/{i}_{side}"),
                           update=removed.parent if removed else None,
                           benchmarks={k: v for k, v in bench.items() if v is not None}))
write_case_summary(case_summary(cases), out.csv, out.md)
