# Reconstruction of each interval x side from its video (docs/design.md §6): frames, SfM, NeRF, fusion.


rule frames:
    input:
        video=video_of,
    output:
        directory(f"{RECON}/frames"),
    log:
        f"{RESULTS}/logs/frames/{{specimen}}_{{interval}}_{{side}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/frames/{{specimen}}_{{interval}}_{{side}}.tsv"
    priority: 20
    conda:
        "../envs/vict.yaml"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=10,
    params:
        **config["frames"],
    script:
        "../scripts/frames.py"


rule sfm:
    input:
        frames=f"{RECON}/frames",
        intrinsics=intrinsics_of,
    output:
        directory(f"{RECON}/sfm"),
    log:
        f"{RESULTS}/logs/sfm/{{specimen}}_{{interval}}_{{side}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/sfm/{{specimen}}_{{interval}}_{{side}}.tsv"
    priority: 20
    conda:
        "../envs/vict.yaml"
    # COLMAP runs on one thread: on two its model differed from run to run (vict.recon.sfm). With more
    # threads (--set-threads sfm=3) the mapper seeds run in parallel processes, to the same model.
    threads: 1
    resources:
        mem_mb=4000,
        runtime=30,
    params:
        sfm=config["sfm"],
    script:
        "../scripts/sfm.py"


rule nerf:
    input:
        frames=f"{RECON}/frames",
        sfm=f"{RECON}/sfm",
    output:
        directory(f"{RECON}/nerf"),
    log:
        f"{RESULTS}/logs/nerf/{{specimen}}_{{interval}}_{{side}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/nerf/{{specimen}}_{{interval}}_{{side}}.tsv"
    priority: 10
    conda:
        "../envs/vict.yaml"
    # One torch thread: two ran 3-6x slower than one when another job shared the cores, so two NeRF
    # jobs side by side use 2 cores best.
    threads: 1
    resources:
        mem_mb=6000,
        runtime=30,
        gpu=1 if config["nerf"]["device"] == "cuda" else 0,
    params:
        nerf=config["nerf"],
    script:
        "../scripts/nerf.py"


rule fuse:
    input:
        # depth.npz and the cameras.json of its views
        nerf=f"{RECON}/nerf",
    output:
        directory(f"{RECON}/fuse"),
    log:
        f"{RESULTS}/logs/fuse/{{specimen}}_{{interval}}_{{side}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/fuse/{{specimen}}_{{interval}}_{{side}}.tsv"
    conda:
        "../envs/vict.yaml"
    threads: 2
    resources:
        mem_mb=4000,
        runtime=10,
    params:
        **config["fuse"],
    script:
        "../scripts/fuse.py"
