"""Rule fuse: TSDF fusion of the NeRF depth maps into recon.stl and cameras.fcsv."""
from pathlib import Path

from vict.workflow import log_to

log_to(snakemake.log[0])  # noqa: F821 - injected by Snakemake

from vict.errors import VictError  # noqa: E402
from vict.recon.fuse import FuseConfig, fuse_depth  # noqa: E402

inp, p = snakemake.input, snakemake.params  # noqa: F821
# The NeRF stage's cameras.json: the cameras its depth maps belong to (the SfM's, or refined by the NeRF).
cameras = Path(inp.nerf) / "cameras.json"
if not cameras.is_file():
    raise VictError(f"{cameras} is missing: this NeRF output predates it; rerun the NeRF (snakemake --forcerun nerf)")
# config.yaml's `fuse` block; keys it leaves unset (or null) take FuseConfig's defaults, as `vict fuse` does
fuse_depth(Path(inp.nerf) / "depth.npz", cameras, snakemake.output[0],  # noqa: F821
           config=FuseConfig.from_options(dict(p.items())))
