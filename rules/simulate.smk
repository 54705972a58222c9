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
    # Priorities (simulate > frames, sfm > nerf > the rest) start every specimen's chain early. They need
    # simulate on one thread: a two-thread job waits until both cores are free at once, and one-thread jobs
    # kept taking the core that freed first (2026-12-20: synth02's simulation waited behind synth01's NeRFs).
    # The videos do not depend on the thread count; --set-threads simulate=2 renders two at a time.
    priority: 30
    conda:
        "../envs/vict.yaml"
    threads: 1
    resources:
        mem_mb=4000,
        runtime=10,
    params:
        seed=lambda wc: SPECIMENS[wc.synthetic].seed,
        preset=lambda wc: SPECIMENS[wc.synthetic].preset,
        look=config["simulate"]["look"],
    script:
        "../scripts/simulate.py"
