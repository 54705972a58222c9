# Figures of each case (issue 5 item 2): viCT against the interval CT, the ray-based update on a slice,
# and the quality of each reconstruction. Input functions come from rules/common.smk.

FIGURES = f"{RESULTS}/figures/{{specimen}}"


def _has_interval_ct(specimen, interval):
    """Whether a case has a ground-truth CT to compare with (as rule all's metrics targets decide)."""
    spec = SPECIMENS[specimen]
    return spec.synthetic or Path(_existing_ct(specimen_root(specimen), f"ct_{interval}")).exists()


def _update_source_label(wc):
    source = update_source(wc)
    if source == pct(wc):
        return "pCT"
    return f"viCT after the {Path(source).parent.name} interval (sequential chain)"


def case_figure_targets():
    """The per-case figures `rule all` asks for: QC per interval x side, update and comparison per interval."""
    targets = []
    for s, i, side in STUDY.cases():
        if awaiting_landmarks(s, i):  # not registered yet: nothing to draw past the reconstruction
            continue
        targets.append(f"{RESULTS}/figures/{s}/{i}_{side}_qc.png")
        targets.append(f"{RESULTS}/figures/{s}/{i}_update_rays.png")
        if _has_interval_ct(s, i):
            targets.append(f"{RESULTS}/figures/{s}/{i}_comparison.png")
    return list(dict.fromkeys(targets))


rule comparison_figure:
    input:
        pct=pct,
        vict=f"{RESULTS}/update/{{specimen}}/{{interval}}/vict",
        gt=interval_ct,
        removed=f"{RESULTS}/update/{{specimen}}/{{interval}}/removed.nrrd",
        side_mrec=f"{RESULTS}/update/{{specimen}}/{{interval}}/mrec_sides",
        metrics=lambda wc: [
            f"{RESULTS}/metrics/{wc.specimen}/{wc.interval}_{side}.json"
            for side in SPECIMENS[wc.specimen].sides
        ],
        truth=rescan_truth,
    output:
        report(
            f"{FIGURES}/{{interval}}_comparison.png",
            caption="../report/case_comparison.rst",
            category="Evaluation",
            labels={"specimen": "{specimen}", "interval": "{interval}", "side": "both", "figure": "comparison"},
        ),
    params:
        sides=lambda wc: list(SPECIMENS[wc.specimen].sides),
        window=config["figures"]["window"],
        tau_hu=config["evaluate"]["tau_hu"],
        roi_margin_mm=config["evaluate"]["roi_margin_mm"],
        pct_series=series_of("pct"),
        gt_series=series_of("interval"),
    log:
        f"{RESULTS}/logs/comparison_figure/{{specimen}}_{{interval}}.log",
    threads: 1
    resources:
        mem_mb=4000,
        runtime=10,
    conda:
        "../envs/vict.yaml"
    script:
        "../scripts/case_figures.py"


rule update_figure:
    input:
        source=update_source,
        removed=f"{RESULTS}/update/{{specimen}}/{{interval}}/removed.nrrd",
        mrec=f"{RESULTS}/update/{{specimen}}/{{interval}}/mrec.nrrd",
        registered=lambda wc: [
            f"{RESULTS}/register/{wc.specimen}/{wc.interval}_{side}"
            for side in SPECIMENS[wc.specimen].sides
        ],
    output:
        report(
            f"{FIGURES}/{{interval}}_update_rays.png",
            caption="../report/case_update_rays.rst",
            category="Update",
            labels={"specimen": "{specimen}", "interval": "{interval}", "side": "both", "figure": "update rays"},
        ),
    params:
        sides=lambda wc: list(SPECIMENS[wc.specimen].sides),
        source_label=_update_source_label,
        update_options={k: v for k, v in config["update"].items() if k != "chain"},
        window=config["figures"]["window"],
        source_series=series_of("source"),
    log:
        f"{RESULTS}/logs/update_figure/{{specimen}}_{{interval}}.log",
    threads: 1
    resources:
        mem_mb=3000,
        runtime=10,
    conda:
        "../envs/vict.yaml"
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
    threads: 1
    resources:
        mem_mb=1000,
        runtime=5,
    conda:
        "../envs/vict.yaml"
    script:
        "../scripts/case_figures.py"
