"""The study's tables: per-case metrics in tidy form, their summaries, and the runtime of each stage.

Every table is a plain :class:`pandas.DataFrame` of numbers, written as CSV for
analysis; its *display* form (strings such as ``0.940 ± 0.013``) is written as
Markdown and as a LaTeX ``tabular`` (booktabs rules).

Conventions, so that the numbers can be checked by hand:

- mean and SD are over cases (specimen x interval x side); SD is the sample SD
  (``ddof=1``), undefined for one case.
- The *range* is the between-specimen range of per-specimen means, the spread
  the paper reports across its cadavers.
- A distance is null in ``metrics.json`` when one mask is empty (infinite
  distance, docs/design.md §7); so is ``removed_precision`` when a method
  removed nothing (always for the static pCT, which removes nothing), and
  ``false_air_protected_ml`` on real specimens (no truth of the protected
  structures). Such a value is NaN in the tidy table and left out of mean, SD
  and range; ``n`` counts the defined values, ``n_null`` the others. The
  static pCT's other resection metrics are defined: recall and DSC 0 (when
  anything was removed), no false air, and all the removed tissue missed.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from vict.errors import VictError
from vict.fsutil import atomic_file

__all__ = [
    "METHODS", "METRICS", "METRIC_LABELS", "PAPER", "INTERVALS", "SIDES",
    "tidy_metrics", "read_tidy", "summary", "per_specimen", "stratified", "runtime_table",
    "summary_display", "grouped_display", "runtime_display", "markdown_table", "latex_table",
    "write_table", "write_study_tables", "write_runtime_table",
]

log = logging.getLogger(__name__)

METHODS = ("viCT", "static pCT")
_JSON_KEY = {"viCT": "viCT", "static pCT": "static_pCT"}
#: The ROI metrics (vict.metrics.compare_masks) then what was removed (vict.metrics.resection_metrics).
METRICS = ("dsc", "jaccard", "hd95_mm", "chamfer_mm2", "msd_mm", "rmsd_mm", "hd_mm",
           "removed_precision", "removed_recall", "removed_dsc", "removed_ml", "truly_removed_ml",
           "false_air_ml", "false_air_deep_ml", "missed_ml", "false_air_protected_ml")
METRIC_LABELS = {
    "dsc": "DSC", "jaccard": "Jaccard", "hd95_mm": "HD95 (mm)", "chamfer_mm2": "Chamfer (mm²)",
    "msd_mm": "MSD (mm)", "rmsd_mm": "RMSD (mm)", "hd_mm": "HD (mm)",
    "removed_precision": "removal precision", "removed_recall": "removal recall", "removed_dsc": "removal DSC",
    "removed_ml": "removed (mL)", "truly_removed_ml": "truly removed (mL)", "false_air_ml": "false air (mL)",
    "false_air_deep_ml": "false air > 0.5 mm deep (mL)", "missed_ml": "missed (mL)",
    "false_air_protected_ml": "false air on protected (mL)",
}
#: The paper's viCT results, mean and SD over 4 cadavers x 3 intervals x 2 sides (docs/design.md §1); no HD given.
PAPER = {
    "dsc": (0.88, 0.05), "jaccard": (0.79, 0.07), "hd95_mm": (0.69, 0.28), "chamfer_mm2": (0.09, 0.05),
    "msd_mm": (0.11, 0.05), "rmsd_mm": (0.32, 0.10),
}
INTERVALS = ("maxillary", "ethmoid", "complete")
SIDES = ("L", "R")

_TIDY_COLUMNS = ["specimen", "interval", "side", "method", "metric", "value"]
_STAT_COLUMNS = ["n", "n_null", "mean", "sd"]
_RECON_STEPS = ("frames", "sfm", "nerf", "fuse")
_TOTAL = "total per video (frames + sfm + nerf + fuse)"
_STAGES = {"simulate": "input", **dict.fromkeys([*_RECON_STEPS, _TOTAL], "reconstruction"), "update": "update",
           "register_interval_ct": "evaluation", "evaluate": "evaluation"}
# The paper's times: reconstruction under 10 min, CT update under 2 min (on two desktop GPUs).
_PAPER_RUNTIME = {_TOTAL: "< 10 min (600 s)", "update": "< 2 min (120 s)"}


# Tidy metrics


def _value(raw, path: Path, key: str) -> float:
    if raw is None:
        return math.nan
    if isinstance(raw, bool) or not isinstance(raw, int | float):
        raise VictError(f"{path}: {key} is {raw!r}, not a number or null; rerun the evaluate rule for this case")
    return float(raw) if math.isfinite(raw) else math.nan


def tidy_metrics(paths: Iterable[str | Path]) -> pd.DataFrame:
    """One row per specimen x interval x side x method x metric from per-case ``metrics.json`` files.

    Columns ``specimen, interval, side, method, metric, value``; ``method`` is
    ``"viCT"`` or ``"static pCT"`` (the unchanged pCT in the same ROI), ``metric``
    one of :data:`METRICS`. Specimens keep the order of ``paths`` (the sheet's);
    intervals follow surgery, sides L then R. A null distance (one mask empty)
    becomes NaN.
    """
    rows, seen = [], set()
    for path in map(Path, paths):
        try:
            m = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise VictError(f"{path}: cannot read the metrics ({exc}); rerun the evaluate rule for this case") from None
        missing = [k for k in ("specimen", "interval", "side", *_JSON_KEY.values()) if k not in m]
        if missing:
            raise VictError(f"{path}: no {', '.join(missing)}; it is not a metrics.json of `vict evaluate`, rerun it")
        case = (str(m["specimen"]), m["interval"], m["side"])
        if case[1] not in INTERVALS or case[2] not in SIDES:
            raise VictError(f"{path}: interval {case[1]!r} / side {case[2]!r} is not one of {INTERVALS} / {SIDES}")
        if case in seen:
            raise VictError(f"{path}: a second metrics file for {'/'.join(case)}; pass each case once")
        seen.add(case)
        for method, key in _JSON_KEY.items():
            for metric in METRICS:
                if metric not in m[key]:
                    raise VictError(f"{path}: {key} has no {metric}; rerun the evaluate rule for this case")
                rows.append((*case, method, metric, _value(m[key][metric], path, f"{key}.{metric}")))
    if not rows:
        raise VictError("no metrics files given; the study has no case with an interval CT to compare with")
    return _sorted(pd.DataFrame(rows, columns=_TIDY_COLUMNS))


def _order(values, levels) -> pd.Series:
    return values.map({v: k for k, v in enumerate(levels)})


def _sorted(df: pd.DataFrame, by: Sequence[str] = ("specimen", "interval", "side", "method", "metric")) -> pd.DataFrame:
    """``df`` sorted by the columns ``by`` that it has: specimens as first seen, the rest in study order."""
    levels = {"interval": INTERVALS, "side": SIDES, "method": METHODS, "metric": METRICS}
    if "specimen" in df.columns:
        levels["specimen"] = list(dict.fromkeys(df["specimen"]))
    by = [c for c in by if c in df.columns]
    return df.sort_values(by, key=lambda col: _order(col, levels[col.name]), kind="stable").reset_index(drop=True)


def read_tidy(path: str | Path) -> pd.DataFrame:
    """The tidy table that :func:`write_study_tables` wrote as CSV (``metrics.csv``)."""
    df = pd.read_csv(path, dtype={"specimen": str})
    if list(df.columns) != _TIDY_COLUMNS:
        raise VictError(f"{path}: columns {list(df.columns)}, expected {_TIDY_COLUMNS}; rebuild it with the "
                        "aggregate_metrics rule")
    return _sorted(df)


# Summaries


def _stats(values: pd.Series) -> pd.Series:
    defined = values.dropna()
    return pd.Series({"n": len(defined), "n_null": len(values) - len(defined), "mean": defined.mean(),
                      "sd": defined.std(ddof=1) if len(defined) > 1 else math.nan})


def _grouped(tidy: pd.DataFrame, by: list[str]) -> pd.DataFrame:
    out = tidy.groupby(by, sort=False)["value"].apply(_stats).unstack().reset_index()
    return out.astype({"n": int, "n_null": int})


def summary(tidy: pd.DataFrame) -> pd.DataFrame:
    """Mean ± SD over all cases per metric and method, the between-specimen range, and the paper's values.

    Columns ``metric, method, n, n_null, mean, sd, n_specimens, specimen_min,
    specimen_max, paper_mean, paper_sd``; the range is that of the per-specimen
    means; the paper's values are given on the viCT rows (NaN elsewhere, and for HD).
    """
    overall = _grouped(tidy, ["metric", "method"])
    means = _grouped(tidy, ["metric", "method", "specimen"]).dropna(subset=["mean"])
    spread = means.groupby(["metric", "method"], sort=False)["mean"].agg(
        n_specimens="count", specimen_min="min", specimen_max="max").reset_index()
    out = overall.merge(spread, on=["metric", "method"], how="left")
    out["n_specimens"] = out["n_specimens"].fillna(0).astype(int)
    paper = [PAPER.get(m) if meth == "viCT" else None for m, meth in zip(out["metric"], out["method"])]
    out["paper_mean"] = [p[0] if p else math.nan for p in paper]
    out["paper_sd"] = [p[1] if p else math.nan for p in paper]
    return _sorted(out, ["metric", "method"])


def per_specimen(tidy: pd.DataFrame) -> pd.DataFrame:
    """Mean ± SD over each specimen's cases: columns ``specimen, method, metric, n, n_null, mean, sd``."""
    return _sorted(_grouped(tidy, ["specimen", "method", "metric"]))


def stratified(tidy: pd.DataFrame) -> pd.DataFrame:
    """Mean ± SD by side and by interval.

    Columns ``stratum`` (side | interval), ``level, method, metric, n, n_null, mean, sd``.
    """
    parts = []
    for stratum in ("side", "interval"):
        part = _sorted(_grouped(tidy, [stratum, "method", "metric"])).rename(columns={stratum: "level"})
        parts.append(part.assign(stratum=stratum))
    return pd.concat(parts, ignore_index=True)[["stratum", "level", "method", "metric", *_STAT_COLUMNS]]


# Runtime


def _read_benchmark(path: Path) -> tuple[float, float]:
    """Wall time (s, median over repeats) and peak RSS (MB) of one Snakemake benchmark file."""
    try:
        bench = pd.read_csv(path, sep="\t")
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise VictError(f"{path}: cannot read the benchmark ({exc}); rerun its job") from None
    if "s" not in bench.columns or bench.empty:
        raise VictError(f"{path}: no 's' column or no row; it is not a Snakemake benchmark file, rerun its job")
    wall = pd.to_numeric(bench["s"], errors="coerce").median()
    rss = pd.to_numeric(bench["max_rss"], errors="coerce").max() if "max_rss" in bench.columns else math.nan
    return float(wall), float(rss)


def runtime_table(benchmark_paths: Iterable[str | Path]) -> pd.DataFrame:
    """Median and max wall time and peak memory of each rule, and of a whole reconstruction, beside the paper.

    ``benchmark_paths`` are Snakemake benchmark files ``<rule>/<job>.tsv``: the
    folder names the rule, the file the job. The row "total per video" sums
    frames + sfm + nerf + fuse of each video (jobs of the same name that have
    all four), the paper's reconstruction time. Columns ``stage, step, n_jobs,
    median_s, max_s, max_rss_mb`` (max_rss in MB, as Snakemake reports it) and
    ``paper``.
    """
    rows = []
    for path in map(Path, benchmark_paths):
        rows.append((path.parent.name, path.stem, *_read_benchmark(path)))
    if not rows:
        raise VictError("no benchmark files given; run the study first (every heavy rule writes one)")
    jobs = pd.DataFrame(rows, columns=["step", "job", "s", "max_rss_mb"])
    steps = jobs[jobs["step"].isin(_RECON_STEPS)]
    complete = steps.groupby("job")["step"].nunique() == len(_RECON_STEPS)
    recon = steps[steps["job"].isin(complete[complete].index)].groupby("job", as_index=False).agg(
        s=("s", "sum"), max_rss_mb=("max_rss_mb", "max"))
    jobs = pd.concat([jobs, recon.assign(step=_TOTAL)], ignore_index=True)
    out = jobs.groupby("step").agg(n_jobs=("s", "size"), median_s=("s", "median"), max_s=("s", "max"),
                                   max_rss_mb=("max_rss_mb", "max"))
    order = ["simulate", *_RECON_STEPS, _TOTAL, "update", "register_interval_ct", "evaluate"]
    order += sorted(set(out.index) - set(order))
    out = out.reindex([s for s in order if s in out.index]).reset_index()
    out.insert(0, "stage", out["step"].map(_STAGES).fillna("other"))
    out["n_jobs"] = out["n_jobs"].astype(int)
    out["paper"] = out["step"].map(_PAPER_RUNTIME).fillna("")
    return out


# Display forms


def _num(x: float, digits: int = 3) -> str:
    return "–" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def _mean_sd(mean: float, sd: float, digits: int = 3) -> str:
    if not np.isfinite(mean):
        return "–"
    return _num(mean, digits) if not np.isfinite(sd) else f"{_num(mean, digits)} ± {_num(sd, digits)}"


def _n(n: int, n_null: int) -> str:
    return f"{n} ({n_null} undefined)" if n_null else f"{n}"


def summary_display(table: pd.DataFrame) -> pd.DataFrame:
    """The :func:`summary` as strings: metric, method, n, mean ± SD, range of specimen means, paper."""
    rng = [
        "–" if k == 0 else (f"{_num(lo)} (1 specimen)" if k == 1 else f"{_num(lo)}–{_num(hi)} ({k} specimens)")
        for k, lo, hi in zip(table["n_specimens"], table["specimen_min"], table["specimen_max"])
    ]
    return pd.DataFrame({
        "metric": table["metric"].map(METRIC_LABELS),
        "method": table["method"],
        "n": [_n(a, b) for a, b in zip(table["n"], table["n_null"])],
        "mean ± SD": [_mean_sd(m, s) for m, s in zip(table["mean"], table["sd"])],
        "range of specimen means": rng,
        "paper (4 cadavers, 24 cases)": [_mean_sd(m, s, 2) for m, s in zip(table["paper_mean"], table["paper_sd"])],
    })


def grouped_display(table: pd.DataFrame, groups: Sequence[str]) -> pd.DataFrame:
    """A :func:`per_specimen` or :func:`stratified` table as strings: a row per group x method, a column per metric.

    ``n`` is the number of cases of the group; a metric with undefined values
    (one mask empty) says over how many the mean is taken.
    """
    keys = [*groups, "method"]
    rows = []
    for key, g in table.groupby(keys, sort=False):
        cells = dict(zip(keys, key))
        cells["n"] = str(int((g["n"] + g["n_null"]).max()))
        for r in g.itertuples():
            cell = _mean_sd(r.mean, r.sd)
            cells[METRIC_LABELS[r.metric]] = f"{cell} (n={r.n})" if r.n_null else cell
        rows.append(cells)
    return pd.DataFrame(rows, columns=[*keys, "n", *(METRIC_LABELS[m] for m in METRICS)]).fillna("–")


def runtime_display(table: pd.DataFrame) -> pd.DataFrame:
    """The :func:`runtime_table` as strings."""
    return pd.DataFrame({
        "stage": table["stage"], "step": table["step"], "jobs": table["n_jobs"].astype(str),
        "median (s)": [_num(v, 1) for v in table["median_s"]], "max (s)": [_num(v, 1) for v in table["max_s"]],
        "peak RSS (MB)": [_num(v, 0) for v in table["max_rss_mb"]], "paper": table["paper"].replace("", "–"),
    })


def markdown_table(display: pd.DataFrame) -> str:
    """A GitHub-flavoured Markdown table of a display frame (cells are used as they are)."""
    def row(cells):
        return "| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |"

    lines = [row(display.columns), "|" + "|".join("---" for _ in display.columns) + "|"]
    lines += [row(r) for r in display.itertuples(index=False)]
    return "\n".join(lines) + "\n"


_LATEX_SPECIAL = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
                  "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}
_LATEX_TEXT = {"±": r"$\pm$", "–": "--", "²": r"$^2$", "<": r"$<$", ">": r"$>$"}


def _latex_cell(text) -> str:
    out = "".join(_LATEX_SPECIAL.get(ch, ch) for ch in str(text))
    for plain, tex in _LATEX_TEXT.items():
        out = out.replace(plain, tex)
    return out


def latex_table(display: pd.DataFrame) -> str:
    r"""A LaTeX ``tabular`` of a display frame, with booktabs rules (``\usepackage{booktabs}``).

    Text columns are left-aligned, the rest right-aligned; LaTeX's special
    characters are escaped and ``±``, ``–``, ``²`` written in LaTeX.
    """
    text_cols = {"metric", "method", "specimen", "stratum", "level", "stage", "step", "paper"}
    spec = "".join("l" if c in text_cols else "r" for c in display.columns)
    lines = [f"\\begin{{tabular}}{{{spec}}}", r"\toprule",
             " & ".join(_latex_cell(c) for c in display.columns) + r" \\", r"\midrule"]
    lines += [" & ".join(_latex_cell(c) for c in r) + r" \\" for r in display.itertuples(index=False)]
    lines += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(lines) + "\n"


# Writers


def write_table(table: pd.DataFrame, paths: Iterable[str | Path], *, display: pd.DataFrame | None = None,
                note: str = "") -> list[Path]:
    """Write ``table`` as CSV and ``display`` as Markdown / LaTeX, by each path's suffix (.csv, .md, .tex).

    ``note`` follows the Markdown table as a paragraph and the LaTeX one as a comment.
    """
    written = []
    for path in map(Path, paths):
        if path.suffix not in {".csv", ".md", ".tex"}:
            raise VictError(f"{path}: unknown table format {path.suffix!r}; use .csv, .md or .tex")
        if path.suffix != ".csv" and display is None:
            raise VictError(f"{path}: a Markdown or LaTeX table needs its display form")
        with atomic_file(path) as tmp:
            if path.suffix == ".csv":
                table.to_csv(tmp, index=False)
            elif path.suffix == ".md":
                tmp.write_text(markdown_table(display) + (f"\n{note}\n" if note else ""), encoding="utf-8")
            else:
                comment = "".join(f"% {line}\n" for line in note.splitlines())
                tmp.write_text(comment + latex_table(display), encoding="utf-8")
        written.append(path)
    return written


_NULL_REASON = {"removed_precision": "nothing removed", "removed_recall": "nothing truly removed",
                "removed_dsc": "", "false_air_protected_ml": "no truth of the protected structures: real specimens"}


def _null_note(tidy: pd.DataFrame) -> str:
    """Which values are undefined and why, grouped by method, reason and cases (a list of up to 4 cases)."""
    nulls = tidy[tidy["value"].isna()]
    if nulls.empty:
        return ""
    n_cases = len(tidy[["specimen", "interval", "side"]].drop_duplicates())
    groups: dict[tuple, list[str]] = {}
    for (metric, method), g in nulls.groupby(["metric", "method"], sort=False):
        cases = tuple(f"{r.specimen} {r.interval} {r.side}" for r in g.itertuples())
        reason = _NULL_REASON.get(metric, "one mask empty: infinite distance")
        groups.setdefault((method, reason, cases), []).append(METRIC_LABELS[metric])
    parts = []
    for (method, reason, cases), labels in groups.items():
        where = (f"all {n_cases} cases" if len(cases) == n_cases else
                 ", ".join(cases) if len(cases) <= 4 else f"{len(cases)} cases")
        parts.append(f"{', '.join(labels)} of the {method} in {where}" + (f" ({reason})" if reason else ""))
    return f"Undefined ({len(nulls)} values, left out of mean, SD and range): " + "; ".join(parts) + "."


def write_study_tables(metric_paths: Iterable[str | Path], *, metrics: str | Path,
                       summary_paths: Iterable[str | Path] = (), per_specimen_paths: Iterable[str | Path] = (),
                       stratified_paths: Iterable[str | Path] = ()) -> pd.DataFrame:
    """Tidy per-case metrics (``metrics``, CSV) and the summary, per-specimen and stratified tables.

    Each ``*_paths`` lists that table's files (.csv, .md, .tex). Returns the tidy table.
    """
    tidy = tidy_metrics(metric_paths)
    n_cases = len(tidy[["specimen", "interval", "side"]].drop_duplicates())
    log.info("%d cases, %d specimen(s)", n_cases, tidy["specimen"].nunique())
    note = _null_note(tidy)
    write_table(tidy, [metrics])
    table = summary(tidy)
    write_table(table, summary_paths, display=summary_display(table), note=note)
    table = per_specimen(tidy)
    write_table(table, per_specimen_paths, display=grouped_display(table, ["specimen"]), note=note)
    table = stratified(tidy)
    write_table(table, stratified_paths, display=grouped_display(table, ["stratum", "level"]), note=note)
    return tidy


def write_runtime_table(benchmark_paths: Iterable[str | Path], paths: Iterable[str | Path]) -> pd.DataFrame:
    """The :func:`runtime_table` of ``benchmark_paths``, written to ``paths`` (.csv, .md, .tex)."""
    table = runtime_table(benchmark_paths)
    note = ("Wall time of each job as Snakemake's benchmark measured it, on this study's machine; the paper's "
            "times are on two desktop GPUs.")
    write_table(table, paths, display=runtime_display(table), note=note)
    return table
