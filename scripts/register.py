"""Rule register: the reconstruction of one interval x side in the pCT's frame."""
from pathlib import Path

from vict.workflow import log_to

log_to(snakemake.log[0])  # noqa: F821 - injected by Snakemake

from vict.register import register_files  # noqa: E402

inp, p = snakemake.input, snakemake.params  # noqa: F821
from vict.errors import VictError  # noqa: E402

moving = inp.landmarks_rec[0] if inp.landmarks_rec else None  # none: the landmark-free automatic mode
if moving is None and not p.automatic:
    raise VictError("no landmarks on the reconstruction and `register: automatic` is false; place them "
                    "(data/README.md) or set `register: automatic: true`")
fuse = Path(inp.fuse)
register_files(inp.landmarks_ct, moving, fuse / "recon.stl", fuse / "cameras.fcsv", snakemake.output[0],  # noqa: F821
               mode=p.mode, refine=p.refine, pct=inp.pct, automatic=moving is None, pct_series_uid=p.pct_series,
               icp_max_distance_mm=p.icp_max_distance_mm, icp_near_factor=p.icp_near_factor,
               cameras_json=Path(inp.sfm) / "cameras.json")
