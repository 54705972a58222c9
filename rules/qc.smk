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
