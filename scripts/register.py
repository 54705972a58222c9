"""Rule register: the reconstruction of one interval x side in the pCT's frame."""
from pathlib import Path

from vict.workflow import log_to

log_to(snakemake.log[0])  # noqa: F821 - injected by Snakemake

from vict.register import register_files  # noqa: E402

inp, p = snakemake.input, snakemake.params  # noqa: F821
moving = inp.landmarks_rec[0] if inp.landmarks_rec else None  # none: the landmark-free automatic mode
fuse = Path(inp.fuse)
register_files(inp.landmarks_ct, moving, fuse / "recon.stl", fuse / "cameras.fcsv", snakemake.output[0],  # noqa: F821
               mode=p.mode, icp=p.icp, pct=inp.pct, automatic=moving is None,
               icp_max_distance_mm=p.icp_max_distance_mm, icp_near_factor=p.icp_near_factor,
               cameras_json=Path(inp.sfm) / "cameras.json")
