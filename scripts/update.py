"""Rule update: the viCT of one interval from both sides' registered reconstructions."""
import json
from pathlib import Path

from vict.workflow import log_to

log_to(snakemake.log[0])  # noqa: F821 - injected by Snakemake

from vict.update import UpdateConfig, update_ct_files  # noqa: E402

inp, out, p, wc = snakemake.input, snakemake.output, snakemake.params, snakemake.wildcards  # noqa: F821
Path(out.side_mrec).mkdir(parents=True, exist_ok=True)
report = update_ct_files(
    inp.source, out.vict,
    meshes=[Path(r) / "registered.stl" for r in inp.registered],
    # paper mode reads the fcsv's `origin`; occlusion mode the registered_cameras.json beside it
    cameras=[Path(r) / "registered_cameras.fcsv" for r in inp.registered],
    mrec_path=out.mrec, removed_path=out.removed,
    side_mrec_paths=[Path(out.side_mrec) / f"mrec_{side}.nrrd" for side in p.sides],
    description=f"vict viCT after {wc.interval}",
    series_uid=p.series_uid,
    rays_path=out.rays,  # the rays carved, which the update figure draws
    # each side's NeRF depth maps, the free space its cameras saw: those the registration recorded in
    # registered_cameras.json (depths=None), as `vict update` by hand finds them
    config=UpdateConfig.from_options(p.options),  # config.yaml's `update`; unset keys: the same defaults
)
Path(out.report).write_text(json.dumps(report, indent=2, default=str))
