"""Rule simulate: a synthetic specimen in the layout of a real one."""
from pathlib import Path

from vict.workflow import log_to

log_to(snakemake.log[0])  # noqa: F821 - injected by Snakemake

from vict.simulate.specimen import simulate_specimen  # noqa: E402

out = Path(snakemake.output.pct).parent  # noqa: F821
simulate_specimen(out, seed=snakemake.params.seed, preset=snakemake.params.preset, specimen_id=out.name,  # noqa: F821
                  workers=snakemake.threads, look=snakemake.params.look)  # noqa: F821
