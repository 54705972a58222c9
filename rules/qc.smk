# Quality of every synthetic reconstruction against the specimen's truth (issue 3): poses, NeRF depth
# (NeRF-only and stereo-refined), fused surface, and the registration's true errors.


rule recon_qc:
    input:
        sfm=f"{RESULTS}/recon/{{synthetic}}/{{interval}}_{{side}}/sfm",
        nerf=f"{RESULTS}/recon/{{synthetic}}/{{interval}}_{{side}}/nerf",
        fuse=f"{RESULTS}/recon/{{synthetic}}/{{interval}}_{{side}}/fuse",
        register=f"{RESULTS}/register/{{synthetic}}/{{interval}}_{{side}}",
        truth=f"{RESULTS}/specimens/{{synthetic}}/truth",
        landmarks_ct=f"{RESULTS}/specimens/{{synthetic}}/landmarks_ct.fcsv",
    output:
        f"{RESULTS}/qc/{{synthetic}}/{{interval}}_{{side}}.json",
    log:
        f"{RESULTS}/logs/recon_qc/{{synthetic}}_{{interval}}_{{side}}.log",
    conda:
        "../envs/vict.yaml"
    threads: 1
    resources:
        mem_mb=3000,
        runtime=10,
    script:
        "../scripts/recon_qc.py"


# Every synthetic case's QC in one table, with a summary over the cases (NeRF convergence count, depth, surface, TRE).
rule qc_table:
    input:
        qc_targets(),
    output:
        csv=report(
            f"{RESULTS}/tables/recon_qc.csv",
            caption="../report/recon_qc_table.rst",
            category="Study",
            labels={"type": "table", "name": "reconstruction QC"},
        ),
        summary_csv=f"{RESULTS}/tables/recon_qc_summary.csv",
        summary_md=f"{RESULTS}/tables/recon_qc_summary.md",
    log:
        f"{RESULTS}/logs/qc_table.log",
    conda:
        "../envs/vict.yaml"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=5,
    script:
        "../scripts/qc_table.py"
