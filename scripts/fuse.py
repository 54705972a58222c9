"""Rule fuse: TSDF fusion of the NeRF depth maps into recon.stl and cameras.fcsv."""
from pathlib import Path

from vict.workflow import log_to

log_to(snakemake.log[0])  # noqa: F821 - injected by Snakemake

from vict.recon.fuse import fuse_depth  # noqa: E402

inp, p = snakemake.input, snakemake.params  # noqa: F821
fuse_depth(Path(inp.nerf) / "depth.npz", Path(inp.sfm) / "cameras.json", snakemake.output[0],  # noqa: F821
           voxel_size=p.voxel_size, keep_components=p.keep_components)
