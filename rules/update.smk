# Registration to the pCT, the viCT update, and evaluation against the interval CT (docs/design.md §6-§7).


rule place_landmarks:
    input:
        landmarks_ct=f"{RESULTS}/specimens/{{synthetic}}/landmarks_ct.fcsv",
        truth=f"{RESULTS}/specimens/{{synthetic}}/truth",
        fuse=f"{RESULTS}/recon/{{synthetic}}/{{interval}}_{{side}}/fuse",
    output:
        fcsv=f"{RESULTS}/recon/{{synthetic}}/{{interval}}_{{side}}/landmarks_rec.fcsv",
        report=f"{RESULTS}/recon/{{synthetic}}/{{interval}}_{{side}}/landmarks_rec.json",
    log:
        f"{RESULTS}/logs/place_landmarks/{{synthetic}}_{{interval}}_{{side}}.log",
    conda:
        "../envs/vict.yaml"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=5,
    params:
        noise_mm=config["place_landmarks"]["noise_mm"],
        max_snap_mm=config["place_landmarks"]["max_snap_mm"],
        seed=lambda wc: SPECIMENS[wc.synthetic].seed,
    script:
        "../scripts/place_landmarks.py"


rule landmarks_template:
    input:
        landmarks_ct=lambda wc: f"{specimen_root(wc.specimen)}/landmarks_ct.fcsv",
        fuse=lambda wc: _recon(wc, "fuse"),
    output:
        f"{RESULTS}/recon/{{specimen}}/{{interval}}_{{side}}/landmarks_rec_template.mrk.json",
    log:
        f"{RESULTS}/logs/landmarks_template/{{specimen}}_{{interval}}_{{side}}.log",
    conda:
        "../envs/vict.yaml"
    threads: 1
    resources:
        mem_mb=500,
        runtime=5,
    params:
        side=lambda wc: wc.side,
        target=lambda wc: f"{specimen_root(wc.specimen)}/landmarks_rec_{wc.interval}_{wc.side}.fcsv",
    script:
        "../scripts/landmarks_template.py"


rule register:
    input:
        landmarks_ct=lambda wc: f"{specimen_root(wc.specimen)}/landmarks_ct.fcsv",
        landmarks_rec=landmarks_rec,
        fuse=lambda wc: _recon(wc, "fuse"),
        pct=pct,
    output:
        directory(f"{RESULTS}/register/{{specimen}}/{{interval}}_{{side}}"),
    log:
        f"{RESULTS}/logs/register/{{specimen}}_{{interval}}_{{side}}.log",
    conda:
        "../envs/vict.yaml"
    threads: 1
    resources:
        mem_mb=3000,
        runtime=10,
    params:
        **config["register"],
        pct_series=series_of("pct"),
    script:
        "../scripts/register.py"


rule update:
    input:
        source=update_source,
        registered=lambda wc: [
            f"{RESULTS}/register/{wc.specimen}/{wc.interval}_{side}" for side in SPECIMENS[wc.specimen].sides
        ],
        # each side's NeRF depth maps: the registration records them in registered_cameras.json and the
        # update carves the free space they saw
        nerf=lambda wc: [
            f"{RESULTS}/recon/{wc.specimen}/{wc.interval}_{side}/nerf" for side in SPECIMENS[wc.specimen].sides
        ],
    output:
        vict=directory(f"{RESULTS}/update/{{specimen}}/{{interval}}/vict"),
        mrec=f"{RESULTS}/update/{{specimen}}/{{interval}}/mrec.nrrd",
        removed=f"{RESULTS}/update/{{specimen}}/{{interval}}/removed.nrrd",
        side_mrec=directory(f"{RESULTS}/update/{{specimen}}/{{interval}}/mrec_sides"),
        rays=f"{RESULTS}/update/{{specimen}}/{{interval}}/rays.npz",
        report=f"{RESULTS}/update/{{specimen}}/{{interval}}/update.json",
    log:
        f"{RESULTS}/logs/update/{{specimen}}_{{interval}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/update/{{specimen}}_{{interval}}.tsv"
    conda:
        "../envs/vict.yaml"
    threads: 1
    resources:
        mem_mb=4000,
        runtime=10,
    params:
        sides=lambda wc: list(SPECIMENS[wc.specimen].sides),
        options={k: v for k, v in config["update"].items() if k != "chain"},
        series_uid=series_of("source"),
    script:
        "../scripts/update.py"


rule register_interval_ct:
    input:
        pct=pct,
        gt=interval_ct,
        truth=rescan_truth,
    output:
        f"{RESULTS}/register_ct/{{specimen}}/{{interval}}.json",
    log:
        f"{RESULTS}/logs/register_interval_ct/{{specimen}}_{{interval}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/register_interval_ct/{{specimen}}_{{interval}}.tsv"
    conda:
        "../envs/vict.yaml"
    threads: 2
    resources:
        mem_mb=4000,
        runtime=10,
    params:
        pct_series=series_of("pct"),
        gt_series=series_of("interval"),
    script:
        "../scripts/register_interval_ct.py"


rule evaluate:
    input:
        ct_registration=f"{RESULTS}/register_ct/{{specimen}}/{{interval}}.json",
        vict=f"{RESULTS}/update/{{specimen}}/{{interval}}/vict",
        side_mrec=f"{RESULTS}/update/{{specimen}}/{{interval}}/mrec_sides",
        gt=interval_ct,
        pct=pct,
        truth=rescan_truth,
    output:
        f"{RESULTS}/metrics/{{specimen}}/{{interval}}_{{side}}.json",
    log:
        f"{RESULTS}/logs/evaluate/{{specimen}}_{{interval}}_{{side}}.log",
    benchmark:
        f"{RESULTS}/benchmarks/evaluate/{{specimen}}_{{interval}}_{{side}}.tsv"
    conda:
        "../envs/vict.yaml"
    threads: 2
    resources:
        mem_mb=4000,
        runtime=10,
    params:
        **config["evaluate"],
        pct_series=series_of("pct"),
        gt_series=series_of("interval"),
    script:
        "../scripts/evaluate.py"
