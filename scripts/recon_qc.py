"""Rule recon_qc: one synthetic reconstruction's errors against truth, stage by stage."""
from vict.workflow import log_to

log_to(snakemake.log[0])  # noqa: F821 - injected by Snakemake

from vict.qc import recon_qc_files  # noqa: E402

inp, wc = snakemake.input, snakemake.wildcards  # noqa: F821
recon_qc_files(snakemake.output[0], inp.sfm, inp.nerf, inp.fuse, inp.truth, interval=wc.interval,  # noqa: F821
               side=wc.side, register_dir=inp.register, landmarks_ct=inp.landmarks_ct)
