"""Rule register: the reconstruction of one interval x side in the pCT's frame."""
from pathlib import Path

from vict.workflow import log_to

log_to(snakemake.log[0])  # noqa: F821 - injected by Snakemake

from vict.register import register_files  # noqa: E402

inp, p = snakemake.input, snakemake.params  # noqa: F821
# No landmarks only when `register: automatic` is true (rules/common.smk's landmarks_rec asks for the
# missing file otherwise): the landmark-free automatic mode.
moving = inp.landmarks_rec[0] if inp.landmarks_rec else None
fuse = Path(inp.fuse)
register_files(inp.landmarks_ct, moving, fuse / "recon.stl", fuse / "cameras.fcsv", snakemake.output[0],  # noqa: F821
               mode=p.mode, refine=p.refine, pct=inp.pct, automatic=moving is None, pct_series_uid=p.pct_series,
               icp_max_distance_mm=p.icp_max_distance_mm, icp_near_factor=p.icp_near_factor,
               cameras_json=fuse / "cameras.json")  # the cameras the surface was fused with
