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
    params:
        config_sha256=config_hash(config),
        repo=workflow.basedir,
    log:
        f"{RESULTS}/logs/provenance.log",
    threads: 1
    resources:
        mem_mb=1000,
        runtime=5,
    conda:
        "../envs/vict.yaml"
    script:
        "../scripts/provenance.py"
