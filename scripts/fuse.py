"""Rule fuse: TSDF fusion of the NeRF depth maps into recon.stl and cameras.fcsv."""
from pathlib import Path

from vict.workflow import log_to

log_to(snakemake.log[0])  # noqa: F821 - injected by Snakemake

from vict.recon.fuse import FuseConfig, fuse_depth  # noqa: E402

inp, p = snakemake.input, snakemake.params  # noqa: F821
# config.yaml's `fuse` block; keys it leaves unset (or null) take FuseConfig's defaults, as `vict fuse` does
fuse_depth(Path(inp.nerf) / "depth.npz", Path(inp.sfm) / "cameras.json", snakemake.output[0],  # noqa: F821
           config=FuseConfig.from_options(dict(p.items())))
