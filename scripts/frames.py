"""Rule frames: sharp frames, masks and frames.json of one interval x side."""
from vict.workflow import log_to

log_to(snakemake.log[0])  # noqa: F821 - injected by Snakemake

from vict.recon.frames import extract_frames  # noqa: E402

p = snakemake.params  # noqa: F821
extract_frames(snakemake.input.video, snakemake.output[0], every_n=p.every_n, working_width=p.working_width,  # noqa: F821
               blur_rel_threshold=p.blur_rel_threshold, min_frames=p.min_frames)
