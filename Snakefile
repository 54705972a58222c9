# vict: the Virtual Intraoperative CT study as a Snakemake workflow.
# `snakemake --cores 2` reproduces the study on the embedded synthetic specimens;
# see README.md and docs/design.md for the data flow.
import os

from snakemake.utils import min_version

min_version("9.0")


configfile: "config/config.yaml"


# Scripts import the vict library from this checkout, also in conda envs and on cluster nodes.
# (Set, not read: so no `envvars:` assertion; os.environ.update keeps snakemake --lint from taking it for one.)
os.environ.update(PYTHONPATH=os.pathsep.join(p for p in (workflow.basedir, os.environ.get("PYTHONPATH")) if p))


include: "rules/common.smk"
include: "rules/simulate.smk"
include: "rules/figures.smk"
include: "rules/recon.smk"
include: "rules/update.smk"
include: "rules/qc.smk"
include: "rules/aggregate.smk"
include: "rules/case_figures.smk"
include: "rules/provenance.smk"


rule all:
    default_target: True
    input:
        all_targets(),
        qc_targets(),
        [f"{RESULTS}/tables/recon_qc.csv"] if qc_targets() else [],
        STUDY_TARGETS,
        case_figure_targets(),
        f"{RESULTS}/provenance.json",
