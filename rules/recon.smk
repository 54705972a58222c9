# Reconstruction of each interval x side from its video (docs/design.md §6): frames, SfM, NeRF, fusion.

rule frames:
    input:
        video=video_of,
    output:
        directory(f"{RECON}/frames"),
    params:
        **config["frames"],
    log:
        f"{RESULTS}/logs/frames/{{specimen}}_{{interval}}_{{side}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/frames/{{specimen}}_{{interval}}_{{side}}.tsv"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=10,
    conda:
        "../envs/vict.yaml"
    script:
        "../scripts/frames.py"


rule sfm:
    input:
        frames=f"{RECON}/frames",
        intrinsics=intrinsics_of,
    output:
        directory(f"{RECON}/sfm"),
    params:
        sfm=config["sfm"],
    log:
        f"{RESULTS}/logs/sfm/{{specimen}}_{{interval}}_{{side}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/sfm/{{specimen}}_{{interval}}_{{side}}.tsv"
    # COLMAP runs on one thread: on two its model differed from run to run (vict.recon.sfm).
    threads: 1
    resources:
        mem_mb=4000,
        runtime=30,
    conda:
        "../envs/vict.yaml"
    script:
        "../scripts/sfm.py"


rule nerf:
    input:
        frames=f"{RECON}/frames",
        sfm=f"{RECON}/sfm",
    output:
        directory(f"{RECON}/nerf"),
    params:
        nerf=config["nerf"],
    log:
        f"{RESULTS}/logs/nerf/{{specimen}}_{{interval}}_{{side}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/nerf/{{specimen}}_{{interval}}_{{side}}.tsv"
    # One torch thread: two ran 3-6x slower than one when another job shared the cores, so two NeRF
    # jobs side by side use 2 cores best.
    threads: 1
    resources:
        mem_mb=6000,
        runtime=30,
        gpu=1 if config["nerf"]["device"] == "cuda" else 0,
    conda:
        "../envs/vict.yaml"
    script:
        "../scripts/nerf.py"


rule fuse:
    input:
        nerf=f"{RECON}/nerf",
        sfm=f"{RECON}/sfm",
    output:
        directory(f"{RECON}/fuse"),
    params:
        **config["fuse"],
    log:
        f"{RESULTS}/logs/fuse/{{specimen}}_{{interval}}_{{side}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/fuse/{{specimen}}_{{interval}}_{{side}}.tsv"
    threads: 2
    resources:
        mem_mb=4000,
        runtime=10,
    conda:
        "../envs/vict.yaml"
    script:
        "../scripts/fuse.py"
