"""Rule provenance: versions, machine, commit and the config's hash of this run."""
from vict.workflow import log_to

log_to(snakemake.log[0])  # noqa: F821 - injected by Snakemake

from vict.provenance import write_provenance  # noqa: E402

write_provenance(snakemake.config, snakemake.params.repo, snakemake.output.json,  # noqa: F821
                 snakemake.output.packages)  # noqa: F821
