# Figures of each case (issue 5 item 2): viCT against the interval CT, the ray-based update on a slice,
# and the quality of each reconstruction. Input functions and the targets come from rules/common.smk.

FIGURES = f"{RESULTS}/figures/{{specimen}}"


rule comparison_figure:
    input:
        pct=pct,
        vict=f"{RESULTS}/update/{{specimen}}/{{interval}}/vict",
        gt=interval_ct,
        removed=f"{RESULTS}/update/{{specimen}}/{{interval}}/removed.nrrd",
        side_mrec=f"{RESULTS}/update/{{specimen}}/{{interval}}/mrec_sides",
        # The interval CT's registration that the evaluation scored with (rule register_interval_ct).
        ct_registration=f"{RESULTS}/register_ct/{{specimen}}/{{interval}}.json",
        metrics=lambda wc: [
            f"{RESULTS}/metrics/{wc.specimen}/{wc.interval}_{side}.json" for side in SPECIMENS[wc.specimen].sides
        ],
        truth=rescan_truth,
    output:
        report(
            f"{FIGURES}/{{interval}}_comparison.png",
            caption="../report/case_comparison.rst",
            category="Evaluation",
            labels={"specimen": "{specimen}", "interval": "{interval}", "side": "both", "figure": "comparison"},
        ),
    log:
        f"{RESULTS}/logs/comparison_figure/{{specimen}}_{{interval}}.log",
    conda:
        "../envs/vict.yaml"
    threads: 1
    resources:
        mem_mb=4000,
        runtime=10,
    params:
        sides=lambda wc: list(SPECIMENS[wc.specimen].sides),
        window=config["figures"]["window"],
        tau_hu=config["evaluate"]["tau_hu"],
        roi_margin_mm=config["evaluate"]["roi_margin_mm"],
        pct_series=series_of("pct"),
        gt_series=series_of("interval"),
    script:
        "../scripts/case_figures.py"


rule update_figure:
    input:
        source=update_source,
        removed=f"{RESULTS}/update/{{specimen}}/{{interval}}/removed.nrrd",
        mrec=f"{RESULTS}/update/{{specimen}}/{{interval}}/mrec.nrrd",
        rays=f"{RESULTS}/update/{{specimen}}/{{interval}}/rays.npz",
        registered=lambda wc: [
            f"{RESULTS}/register/{wc.specimen}/{wc.interval}_{side}" for side in SPECIMENS[wc.specimen].sides
        ],
    output:
        report(
            f"{FIGURES}/{{interval}}_update_rays.png",
            caption="../report/case_update_rays.rst",
            category="Update",
            labels={"specimen": "{specimen}", "interval": "{interval}", "side": "both", "figure": "update rays"},
        ),
    log:
        f"{RESULTS}/logs/update_figure/{{specimen}}_{{interval}}.log",
    conda:
        "../envs/vict.yaml"
    threads: 1
    resources:
        mem_mb=3000,
        runtime=10,
    params:
        sides=lambda wc: list(SPECIMENS[wc.specimen].sides),
        source_label=_update_source_label,
        update_options={k: v for k, v in config["update"].items() if k != "chain"},
        window=config["figures"]["window"],
        source_series=series_of("source"),
    script:
        "../scripts/case_figures.py"


rule recon_qc_figure:
    input:
        nerf=f"{RECON}/nerf",
        sfm=f"{RECON}/sfm",
        register=f"{RESULTS}/register/{{specimen}}/{{interval}}_{{side}}",
    output:
        report(
            f"{FIGURES}/{{interval}}_{{side}}_qc.png",
            caption="../report/case_recon_qc.rst",
            category="Reconstruction",
            labels={"specimen": "{specimen}", "interval": "{interval}", "side": "{side}", "figure": "QC"},
        ),
    log:
        f"{RESULTS}/logs/recon_qc_figure/{{specimen}}_{{interval}}_{{side}}.log",
    conda:
        "../envs/vict.yaml"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=5,
    script:
        "../scripts/case_figures.py"
