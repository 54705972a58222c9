# Figures of each specimen's input data: CT slices and video frames.


rule specimen_figures:
    input:
        pct=pct,
        cts=interval_cts,
        videos=videos,
    output:
        slices=report(
            f"{RESULTS}/figures/{{specimen}}/ct_slices.png",
            caption="../report/ct_slices.rst",
            category="Specimens",
            labels={"specimen": "{specimen}", "figure": "CT slices"},
        ),
        montage=report(
            f"{RESULTS}/figures/{{specimen}}/video_montage.png",
            caption="../report/video_montage.rst",
            category="Specimens",
            labels={"specimen": "{specimen}", "figure": "video frames"},
        ),
    log:
        f"{RESULTS}/logs/specimen_figures/{{specimen}}.log",
    conda:
        "../envs/vict.yaml"
    threads: 1
    resources:
        mem_mb=3000,
        runtime=10,
    params:
        window=config["figures"]["window"],
        montage_frames=config["figures"]["montage_frames"],
        pct_series=series_of("pct"),
        ct_series=lambda wc: [SPECIMENS[wc.specimen].series_uid(Path(ct).name.split(".")[0]) for ct in interval_cts(wc)],
        specimen=lambda wc: wc.specimen,
    script:
        "../scripts/specimen_figures.py"
