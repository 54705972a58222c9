"""Rule case_summary: one row per case (registration, update, reconstruction, time), with or without CT."""
from pathlib import Path

from vict.workflow import log_to

log_to(snakemake.log[0])  # noqa: F821 - injected by Snakemake

from vict.report.cases import CaseFiles, case_summary, write_case_summary  # noqa: E402

inp, out, p = snakemake.input, snakemake.output, snakemake.params  # noqa: F821


def made(paths, *parts):
    """The input among `paths` whose path holds these parts in order (None: the case has none)."""
    suffix = "/".join(parts)
    return next((Path(x) for x in paths if suffix in str(x)), None)


cases = []
for specimen, interval, side in p.cases:
    case = f"{specimen}/{interval}_{side}"
    removed = made(inp.removed, specimen, interval, "removed.nrrd")
    benchmarks = {step: made(inp.benchmarks, step, f"{specimen}_{interval}_{side}.tsv")
                  for step in ("frames", "sfm", "nerf", "fuse")}
    benchmarks["update"] = made(inp.benchmarks, "update", f"{specimen}_{interval}.tsv")
    cases.append(CaseFiles(specimen, interval, side, sfm=made(inp.sfm, case, "sfm"), fuse=made(inp.fuse, case, "fuse"),
                           register=made(inp.register, case), update=removed.parent if removed else None,
                           benchmarks={k: v for k, v in benchmarks.items() if v is not None}))
write_case_summary(case_summary(cases), out.csv, out.md)
