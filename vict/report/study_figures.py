"""Figures of the study's results across specimens, from the tidy metrics table.

:func:`summary_figure`: one panel per metric, a box per method with a point per
case (specimen x interval x side) and the paper's mean ± SD beside them.
:func:`stratified_figure`: the same metrics by interval (x) and side (columns),
the paper's mean ± SD as a band. Both read the table of
:func:`vict.report.tables.tidy_metrics`; each figure is saved once per path,
in the format of its suffix (PNG at 150 dpi, PDF).
"""

from __future__ import annotations

import contextlib
import logging
import warnings
from collections.abc import Iterable, Sequence
from pathlib import Path

import pandas as pd

from vict.errors import VictError
from vict.fsutil import atomic_file
from vict.report.tables import INTERVALS, METHODS, METRIC_LABELS, PAPER, SIDES, read_tidy

__all__ = ["FIGURE_METRICS", "summary_figure", "stratified_figure", "write_study_figures"]

log = logging.getLogger(__name__)

#: The metrics the paper reports, in its order (HD has no published value and stays in the tables), then what the
#: update removed against what the surgery removed (the removed volumes themselves stay in the tables).
FIGURE_METRICS = ("dsc", "jaccard", "hd95_mm", "chamfer_mm2", "msd_mm", "rmsd_mm",
                  "removed_precision", "removed_recall", "removed_dsc", "false_air_ml", "false_air_deep_ml",
                  "missed_ml", "false_air_protected_ml")
_NCOLS = 4
METHOD_COLORS = {"viCT": "#1f77b4", "static pCT": "#ff7f0e"}
PAPER_COLOR = "0.2"
DPI = 150


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


@contextlib.contextmanager
def _quiet_seaborn():
    """seaborn 0.13 passes matplotlib 3.11 the deprecated ``vert`` argument of boxplots; nothing to act on."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="vert: bool was deprecated")
        yield


def _checked(tidy: pd.DataFrame) -> pd.DataFrame:
    need = {"specimen", "interval", "side", "method", "metric", "value"}
    if not need <= set(tidy.columns):
        raise VictError(f"the metrics table has columns {sorted(tidy.columns)}, not {sorted(need)}; "
                        "build it with vict.report.tables.tidy_metrics")
    data = tidy[tidy["metric"].isin(FIGURE_METRICS)]
    if data["value"].notna().sum() == 0:
        raise VictError("the metrics table has no defined value of " + ", ".join(FIGURE_METRICS) + "; nothing to plot")
    return data


def _save(fig, paths: Iterable[str | Path]) -> list[Path]:
    written = []
    for path in map(Path, paths):
        if path.suffix not in {".png", ".pdf", ".svg"}:
            raise VictError(f"{path}: unknown figure format {path.suffix!r}; use .png, .pdf or .svg")
        with atomic_file(path) as tmp:
            fig.savefig(tmp, dpi=DPI, bbox_inches="tight")
        written.append(path)
    return written


def _not_measured(ax, metric: str) -> None:
    ax.text(0.5, 0.5, "no defined value", transform=ax.transAxes, ha="center", va="center", color="0.4")
    ax.set_title(METRIC_LABELS[metric].split(" (")[0], fontsize=11)
    ax.set_xticks([])
    ax.set_yticks([])


def _cases(tidy: pd.DataFrame) -> str:
    n_cases = len(tidy[["specimen", "interval", "side"]].drop_duplicates())
    n_spec = tidy["specimen"].nunique()
    return f"{n_cases} case{'s' * (n_cases != 1)} ({n_spec} specimen{'s' * (n_spec != 1)})"


@_quiet_seaborn()
def summary_figure(tidy: pd.DataFrame, paths: Sequence[str | Path]) -> list[Path]:
    """Box plots per method, a point per case coloured by specimen, the paper's mean ± SD beside them.

    One panel per metric of :data:`FIGURE_METRICS`. Tick labels give the number
    of cases with a defined value (a distance is undefined when one mask is empty).
    """
    import seaborn as sns

    plt = _pyplot()
    data = _checked(tidy)
    specimens = list(dict.fromkeys(data["specimen"]))
    palette = dict(zip(specimens, sns.color_palette("dark", len(specimens))))
    order = [*METHODS, "paper"]
    nrows = -(-len(FIGURE_METRICS) // _NCOLS)
    fig, axes = plt.subplots(nrows, _NCOLS, figsize=(3.6 * _NCOLS, 3.5 * nrows + 0.4))
    for ax in axes.flat[len(FIGURE_METRICS):]:
        ax.set_axis_off()
    for ax, metric in zip(axes.flat, FIGURE_METRICS):
        d = data[data["metric"] == metric].dropna(subset=["value"])
        if d.empty:  # e.g. protected false air of a study of real specimens only
            _not_measured(ax, metric)
            continue
        sns.boxplot(d, x="method", y="value", order=order, hue="method", palette=METHOD_COLORS, width=0.55,
                    showfliers=False, boxprops={"alpha": 0.45}, legend=False, ax=ax)
        sns.stripplot(d, x="method", y="value", order=order, hue="specimen", hue_order=specimens, palette=palette,
                      jitter=0.18, size=5, edgecolor="white", linewidth=0.5, legend=False, ax=ax)
        if metric in PAPER:
            mean, sd = PAPER[metric]
            ax.errorbar(2, mean, yerr=sd, fmt="D", color=PAPER_COLOR, markersize=6, capsize=6, lw=1.5)
        counts = d.groupby("method")["value"].size()
        ax.set_xticks(range(3), [f"{m}\nn = {counts.get(m, 0)}" for m in METHODS] + ["paper\nmean ± SD"])
        ax.set_xlabel("")
        ax.set_ylabel(METRIC_LABELS[metric])
        ax.set_title(METRIC_LABELS[metric].split(" (")[0], fontsize=11)
        ax.grid(axis="y", alpha=0.3)
    handles = [plt.Line2D([], [], ls="", marker="o", color=palette[s], label=s) for s in specimens]
    handles.append(plt.Line2D([], [], ls="-", marker="D", color=PAPER_COLOR,
                              label="paper viCT, mean ± SD (4 cadavers, 24 cases)"))
    fig.legend(handles=handles, loc="lower center", ncol=min(len(handles), 6), frameon=False, fontsize=9,
               bbox_to_anchor=(0.5, -0.01))
    fig.suptitle(f"viCT and the unchanged pCT against interval CT: {_cases(data)}; a point per case",
                 fontsize=12)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    written = _save(fig, paths)
    plt.close(fig)
    return written


@_quiet_seaborn()
def stratified_figure(tidy: pd.DataFrame, paths: Sequence[str | Path]) -> list[Path]:
    """The metrics by interval (x axis) and side (columns), a box per method, the paper's mean ± SD as a band.

    A row per metric of :data:`FIGURE_METRICS`; only the sides and intervals in
    ``tidy`` are drawn, each box over the specimens of that interval and side.
    """
    import seaborn as sns

    plt = _pyplot()
    data = _checked(tidy).dropna(subset=["value"])
    sides = [s for s in SIDES if s in set(data["side"])]
    intervals = [i for i in INTERVALS if i in set(data["interval"])]
    width = 1.6 + 2.6 * len(sides) * max(1, len(intervals) / 2)
    fig, axes = plt.subplots(len(FIGURE_METRICS), len(sides), figsize=(width, 2.2 * len(FIGURE_METRICS) + 0.8),
                             squeeze=False, sharex=True)
    for r, metric in enumerate(FIGURE_METRICS):
        for c, side in enumerate(sides):
            ax = axes[r, c]
            d = data[(data["metric"] == metric) & (data["side"] == side)]
            if d.empty:
                _not_measured(ax, metric)
                continue
            if metric in PAPER:
                mean, sd = PAPER[metric]
                ax.axhspan(mean - sd, mean + sd, color=PAPER_COLOR, alpha=0.12, lw=0)
                ax.axhline(mean, color=PAPER_COLOR, lw=1, ls="--", alpha=0.7)
            sns.boxplot(d, x="interval", y="value", order=intervals, hue="method", hue_order=list(METHODS),
                        palette=METHOD_COLORS, width=0.7, showfliers=False, boxprops={"alpha": 0.45}, legend=False,
                        ax=ax)
            sns.stripplot(d, x="interval", y="value", order=intervals, hue="method", hue_order=list(METHODS),
                          palette=METHOD_COLORS, dodge=True, jitter=0.08, size=5, edgecolor="white", linewidth=0.5,
                          legend=False, ax=ax)
            ax.set_xlabel("interval" if r == len(FIGURE_METRICS) - 1 else "")
            ax.set_ylabel(METRIC_LABELS[metric] if c == 0 else "")
            if r == 0:
                ax.set_title(f"side {side}", fontsize=11)
            ax.grid(axis="y", alpha=0.3)
        # the same y range across sides, so the columns compare at a glance
        drawn = [ax for ax in axes[r] if ax.get_yticks().size]
        if drawn:
            lo = min(ax.get_ylim()[0] for ax in drawn)
            hi = max(ax.get_ylim()[1] for ax in drawn)
            for ax in drawn:
                ax.set_ylim(lo, hi)
    handles = [plt.Rectangle((0, 0), 1, 1, color=METHOD_COLORS[m], alpha=0.6, label=m) for m in METHODS]
    handles.append(plt.Rectangle((0, 0), 1, 1, color=PAPER_COLOR, alpha=0.2,
                                 label="paper viCT, mean ± SD (24 cases)"))
    fig.legend(handles=handles, loc="lower center", ncol=3, frameon=False, fontsize=9, bbox_to_anchor=(0.5, 0))
    fig.suptitle(f"By interval and side\n{_cases(data)}; a point per specimen", fontsize=12)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    written = _save(fig, paths)
    plt.close(fig)
    return written


def write_study_figures(metrics_csv: str | Path, *, summary: Sequence[str | Path],
                        stratified: Sequence[str | Path]) -> None:
    """Both figures from the tidy ``metrics.csv`` (rule aggregate_metrics), each to its paths (.png, .pdf)."""
    tidy = read_tidy(metrics_csv)
    log.info("figures of %s", _cases(tidy))
    summary_figure(tidy, summary)
    stratified_figure(tidy, stratified)
