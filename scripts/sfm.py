"""Rule sfm: COLMAP poses of one interval x side."""
from vict.workflow import log_to

log_to(snakemake.log[0])  # noqa: F821 - injected by Snakemake

from vict.recon.sfm import run_sfm_on_frames  # noqa: E402

inp, p = snakemake.input, snakemake.params  # noqa: F821
run_sfm_on_frames(inp.frames, snakemake.output[0], intrinsics_path=inp.intrinsics[0] if inp.intrinsics else None,  # noqa: F821
                  workers=snakemake.threads, **p.sfm)  # noqa: F821
