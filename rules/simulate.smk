# Synthetic specimens: `vict simulate` writes the layout of a real specimen (docs/design.md §4).


rule simulate:
    output:
        pct=directory(f"{RESULTS}/specimens/{{synthetic}}/pct"),
        cts=[directory(f"{RESULTS}/specimens/{{synthetic}}/ct_{i}") for i in ALL_INTERVALS],
        videos=expand(
            f"{RESULTS}/specimens/{{{{synthetic}}}}/video_{{interval}}_{{side}}.mp4",
            interval=ALL_INTERVALS,
            side=["L", "R"],
        ),
        landmarks=f"{RESULTS}/specimens/{{synthetic}}/landmarks_ct.fcsv",
        intrinsics=f"{RESULTS}/specimens/{{synthetic}}/intrinsics.json",
        truth=directory(f"{RESULTS}/specimens/{{synthetic}}/truth"),
        summary=f"{RESULTS}/specimens/{{synthetic}}/simulate.json",
    log:
        f"{RESULTS}/logs/simulate/{{synthetic}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/simulate/{{synthetic}}.tsv"
    # Priorities (simulate > frames, sfm > nerf > the rest) start every specimen's long chain early: without
    # them Snakemake ran one specimen's simulation last, and its videos' NeRFs made the study's tail.
    priority: 30
    conda:
        "../envs/vict.yaml"
    threads: 2
    resources:
        mem_mb=4000,
        runtime=10,
    params:
        seed=lambda wc: SPECIMENS[wc.synthetic].seed,
        preset=lambda wc: SPECIMENS[wc.synthetic].preset,
        look=config["simulate"]["look"],
    script:
        "../scripts/simulate.py"
