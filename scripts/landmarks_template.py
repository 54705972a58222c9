"""Rule landmarks_template: the CT landmarks of one side as a Slicer point list to place on recon.stl."""
from pathlib import Path

from vict.workflow import log_to

log_to(snakemake.log[0])  # noqa: F821 - injected by Snakemake

import logging  # noqa: E402

from vict.landmarks import write_landmark_template  # noqa: E402

inp, p = snakemake.input, snakemake.params  # noqa: F821
summary = write_landmark_template(inp.landmarks_ct, snakemake.output[0], p.side)  # noqa: F821
logging.getLogger("vict").warning(
    "%d landmarks to place: load %s and %s in 3D Slicer, place each point on the surface, save as %s",
    len(summary["labels"]), Path(inp.fuse) / "recon.stl", snakemake.output[0], p.target)  # noqa: F821
