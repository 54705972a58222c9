# The study's tables, summary figures and runtime across every case (issue 5). Included last: the
# benchmark inputs come from the other rules' `benchmark:` patterns.
TABLES = f"{RESULTS}/tables"
STUDY_FIGURES = f"{RESULTS}/figures/study"


# Every case's metrics.json: exactly those rule all asks for (the cases with an interval CT).
METRIC_FILES = [t for t in all_targets() if t.startswith(f"{RESULTS}/metrics/")]
# The benchmark file of every job of the study that writes one, from the same case list.
BENCHMARK_FILES = (
    [rules.simulate.benchmark.format(synthetic=s) for s in SYNTHETIC]
    + [
        getattr(rules, step).benchmark.format(specimen=s, interval=i, side=side)
        for step in ("frames", "sfm", "nerf", "fuse")
        for s, i, side in STUDY.cases()
    ]
    + [
        rules.update.benchmark.format(specimen=s, interval=i)
        for s, i in dict.fromkeys((s, i) for s, i, _ in STUDY.cases())
        if not awaiting_landmarks(s, i)
    ]
    + [
        rules.register_interval_ct.benchmark.format(specimen=s, interval=i)
        for s, i in dict.fromkeys((s, i) for s, i, _ in STUDY.cases())
        if any(f"{RESULTS}/metrics/{s}/{i}_{side}.json" in METRIC_FILES for side in SPECIMENS[s].sides)
    ]
    + [
        rules.evaluate.benchmark.format(specimen=s, interval=i, side=side)
        for s, i, side in STUDY.cases()
        if f"{RESULTS}/metrics/{s}/{i}_{side}.json" in METRIC_FILES
    ]
)


rule case_summary:
    input:
        sfm=_case_inputs("sfm"),
        fuse=_case_inputs("fuse"),
        register=_case_inputs("register"),
        removed=_case_inputs("update"),
        benchmarks=[b for b in BENCHMARK_FILES if Path(b).parent.name in ("frames", "sfm", "nerf", "fuse", "update")],
    output:
        csv=report(
            f"{TABLES}/cases.csv",
            caption="../report/case_summary.rst",
            category="Study",
            labels={"type": "table", "name": "cases"},
        ),
        md=f"{TABLES}/cases.md",
    log:
        f"{RESULTS}/logs/case_summary.log",
    conda:
        "../envs/vict.yaml"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=5,
    params:
        cases=case_summary_files(),
    script:
        "../scripts/case_summary.py"


# What rule all asks for: the runtime table, the per-case summary, and the metric tables and figures when a
# case has metrics.
STUDY_TARGETS = [f"{TABLES}/runtime.csv", f"{TABLES}/cases.csv"] + (
    [f"{TABLES}/summary.csv", f"{STUDY_FIGURES}/summary.png"] if METRIC_FILES else []
)


rule aggregate_metrics:
    input:
        metrics=METRIC_FILES,
    output:
        metrics=report(
            f"{TABLES}/metrics.csv",
            caption="../report/metrics_table.rst",
            category="Study",
            labels={"type": "table", "name": "metrics"},
        ),
        summary_csv=report(
            f"{TABLES}/summary.csv",
            caption="../report/summary_table.rst",
            category="Study",
            labels={"type": "table", "name": "summary"},
        ),
        summary_md=f"{TABLES}/summary.md",
        summary_tex=f"{TABLES}/summary.tex",
        per_specimen_csv=report(
            f"{TABLES}/per_specimen.csv",
            caption="../report/per_specimen_table.rst",
            category="Study",
            labels={"type": "table", "name": "per_specimen"},
        ),
        per_specimen_md=f"{TABLES}/per_specimen.md",
        per_specimen_tex=f"{TABLES}/per_specimen.tex",
        stratified_csv=report(
            f"{TABLES}/stratified.csv",
            caption="../report/stratified_table.rst",
            category="Study",
            labels={"type": "table", "name": "stratified"},
        ),
        stratified_md=f"{TABLES}/stratified.md",
        stratified_tex=f"{TABLES}/stratified.tex",
    log:
        f"{RESULTS}/logs/aggregate_metrics.log",
    conda:
        "../envs/vict.yaml"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=5,
    script:
        "../scripts/aggregate.py"


rule runtime_table:
    input:
        benchmarks=BENCHMARK_FILES,
    output:
        csv=report(
            f"{TABLES}/runtime.csv",
            caption="../report/runtime_table.rst",
            category="Study",
            labels={"type": "table", "name": "runtime"},
        ),
        md=f"{TABLES}/runtime.md",
    log:
        f"{RESULTS}/logs/runtime_table.log",
    conda:
        "../envs/vict.yaml"
    threads: 1
    resources:
        mem_mb=1000,
        runtime=5,
    script:
        "../scripts/aggregate.py"


rule study_figures:
    input:
        metrics=f"{TABLES}/metrics.csv",
    output:
        summary_png=report(
            f"{STUDY_FIGURES}/summary.png",
            caption="../report/study_summary.rst",
            category="Study",
            labels={"type": "figure", "name": "summary"},
        ),
        summary_pdf=f"{STUDY_FIGURES}/summary.pdf",
        stratified_png=report(
            f"{STUDY_FIGURES}/stratified.png",
            caption="../report/study_stratified.rst",
            category="Study",
            labels={"type": "figure", "name": "by interval and side"},
        ),
        stratified_pdf=f"{STUDY_FIGURES}/stratified.pdf",
    log:
        f"{RESULTS}/logs/study_figures.log",
    conda:
        "../envs/vict.yaml"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=5,
    script:
        "../scripts/study_figures.py"
