# Provenance of the results: dependency versions, machine, commit and the config's hash (issue 7).


rule provenance:
    input:
        # rerun when the pinned versions change
        requirements=os.path.join(workflow.basedir, "requirements.txt"),
    output:
        json=f"{RESULTS}/provenance.json",
        packages=report(
            f"{RESULTS}/provenance_packages.csv",
            caption="../report/provenance.rst",
            category="Study",
            labels={"type": "table", "name": "software versions"},
        ),
    log:
        f"{RESULTS}/logs/provenance.log",
    conda:
        "../envs/vict.yaml"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=5,
    params:
        config_sha256=config_hash(config),
        repo=lambda wc, input: os.path.dirname(os.path.abspath(input.requirements)),
    script:
        "../scripts/provenance.py"
