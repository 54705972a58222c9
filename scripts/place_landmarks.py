"""Rule place_landmarks: the CT landmarks a reader would click on a synthetic reconstruction."""
import json
from pathlib import Path

from vict.workflow import log_to

log_to(snakemake.log[0])  # noqa: F821 - injected by Snakemake

from vict.landmarks_sim import place_landmarks  # noqa: E402

inp, out, wc, p = snakemake.input, snakemake.output, snakemake.wildcards, snakemake.params  # noqa: F821
truth, fuse = Path(inp.truth), Path(inp.fuse)
report = place_landmarks(inp.landmarks_ct, truth / "anatomy.json", truth / f"cameras_{wc.interval}_{wc.side}.json",
                         fuse / "cameras.fcsv", fuse / "recon.stl", out.fcsv, interval=wc.interval, side=wc.side,
                         noise_mm=p.noise_mm, max_snap_mm=p.max_snap_mm, seed=p.seed,
                         truth_depth_npz=truth / f"depth_{wc.interval}_{wc.side}.npz",
                         rec_cameras_json=fuse / "cameras.json")  # the fused cameras: centres and orientations
Path(out.report).write_text(json.dumps(report, indent=2, default=str))
