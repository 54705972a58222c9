"""Rule nerf: depth maps of one interval x side by the depth-supervised NeRF with virtual stereo."""
from vict.workflow import log_to, nerf_config

log_to(snakemake.log[0])  # noqa: F821 - injected by Snakemake

from vict.recon.nerf_stage import run_nerf_stage  # noqa: E402

inp = snakemake.input  # noqa: F821
run_nerf_stage(inp.frames, inp.sfm, snakemake.output[0], config=nerf_config(snakemake.params.nerf))  # noqa: F821
