"""The reconstruction QC figure of one interval x side: NeRF rounds (PSNR, depth convergence and error),
the SfM report's numbers and the registration's residuals and leave-one-out TRE, read from the JSON that
those stages wrote (``nerf/qc.json``, ``sfm/sfm_report.json``, ``register_report.json``).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vict.errors import VictError
from vict.report.drawing import pyplot, save_figure

__all__ = ["recon_qc_figure"]

PathLike = str | os.PathLike


def _load_json(path: PathLike | None, what: str) -> dict | None:
    if path is None:
        return None
    p = Path(path)
    if p.is_dir():
        p = p / {"NeRF qc": "qc.json", "SfM report": "sfm_report.json", "registration report":
                 "register_report.json"}[what]
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise VictError(f"{p}: not a readable {what} ({exc}); rerun the stage that writes it") from exc


def _fmt(v: Any) -> str:
    if isinstance(v, int) and not isinstance(v, bool):
        return f"{v:,}"
    if isinstance(v, float):
        return f"{v:,.0f}" if abs(v) >= 100 else f"{v:.3g}"
    if isinstance(v, list):
        return ", ".join(_fmt(x) for x in v) if len(v) <= 4 else f"{len(v)} items"
    return str(v)


def _round_axis(ax, rounds: Sequence[int]) -> None:
    """Integer ticks at the rounds, half a round of margin either side."""
    ax.set_xticks(list(rounds))
    ax.set_xlim(min(rounds) - 0.5, max(rounds) + 0.5)



def _psnr_panel(ax, rounds: Sequence[dict], r: Sequence[int]) -> None:
    """Train and held-out PSNR per NeRF round, each round's iterations (and depth supervision) above it."""
    for key, style, label in (("train_psnr_db", "s--", "training"), ("heldout_psnr_db", "o-", "held-out")):
        y = [e.get(key) for e in rounds]
        if any(v is not None for v in y):
            ax.plot(r, [np.nan if v is None else v for v in y], style, label=label)
    ax.set(xlabel="round", ylabel="PSNR (dB)", title="NeRF: PSNR per round")
    _round_axis(ax, r)
    ax.margins(y=0.15)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    for x, e in zip(r, rounds):
        note = f"{e.get('iterations', '?')} it" + (", depth-sup." if e.get("depth_supervised") else "")
        ax.annotate(note, (x, e.get("train_psnr_db") or np.nan), xytext=(0, 8), textcoords="offset points",
                    ha="center", fontsize=7)


def _depth_panel(ax, qc: dict, rounds: Sequence[dict], r: Sequence[int]) -> list[str]:
    """The median relative depth change between rounds (the convergence test, with its tolerance) and the
    ``*depth_error*`` keys against truth (relative in %, ``*_mm`` on a second axis); returns those keys."""
    keys = sorted({k for e in rounds for k in e if "depth_error" in k})
    rel_keys = [k for k in keys if not k.endswith("_mm")]
    mm_keys = [k for k in keys if k.endswith("_mm")]
    change = [e.get("median_rel_depth_change") for e in rounds]
    if any(v is not None for v in change):
        ax.plot(r, [np.nan if v is None else 100 * v for v in change], "o-", color="k",
                label="median rel. depth change from previous round")
        tol = (qc.get("settings") or {}).get("tol")
        if tol is not None:
            ax.axhline(100 * tol, color="k", ls=":", lw=1, label=f"tolerance {100 * tol:g} %")
        last = change[-1]
        if last is not None:
            verdict = "converged" if tol is not None and last < tol else "not converged"
            ax.annotate(f"{100 * last:.1f} % ({verdict})", (r[-1], 100 * last), xytext=(0, -10),
                        textcoords="offset points", ha="center", va="top", fontsize=8)
    for key in rel_keys:
        ax.plot(r, [np.nan if e.get(key) is None else 100 * e[key] for e in rounds], "s--",
                label=key.replace("median_rel_depth_error_", "median rel. depth error vs truth: "))
    ax.set(xlabel="round", ylabel="relative depth (%)", title="NeRF: depth convergence and error")
    if mm_keys:
        twin = ax.twinx()
        for key in mm_keys:
            twin.plot(r, [np.nan if e.get(key) is None else e[key] for e in rounds], "^-.", label=key)
        twin.set_ylabel("depth error (mm)")
        twin.legend(fontsize=7, loc="lower right")
    if not keys:
        ax.text(0.5, 0.12, "no depth error vs truth in qc.json", transform=ax.transAxes, ha="center",
                fontsize=9, color="0.4")
    if not rel_keys and all(v is None for v in change):
        ax.text(0.5, 0.5, "one round: no depth change", transform=ax.transAxes, ha="center", fontsize=9,
                color="0.4")
    _round_axis(ax, r)
    ax.set_ylim(bottom=0)
    ax.margins(y=0.25)
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="upper left")
    return keys


def _numbers_panel(ax, qc: dict, sfm: dict, rounds: Sequence[dict]) -> None:
    """The SfM report's numbers and the NeRF's frames, render size, device and time, as a table of text."""
    ax.axis("off")
    lines = [("registered / total frames", f"{sfm.get('registered', '?')} / {sfm.get('total', '?')}"),
             ("mean reprojection error", f"{_fmt(sfm.get('mean_reprojection_error_px'))} px"),
             ("mean keypoints per frame", _fmt(sfm.get("mean_keypoints_per_frame"))),
             ("3D points", _fmt(sfm.get("points3D"))),
             ("mean track length", _fmt(sfm.get("mean_track_length"))),
             ("camera model, matching", f"{sfm.get('camera_model', '?')}, {sfm.get('matching', '?')}"),
             ("reconstructions", _fmt(sfm.get("num_reconstructions"))),
             ("unregistered frames", _fmt(sfm.get("unregistered", []) or "none")),
             ("SfM time", f"{_fmt(sfm.get('wall_s'))} s"),
             ("", ""),
             ("NeRF frames (held out)", f"{qc.get('frames', '?')} ({qc.get('held_out', '?')})"),
             ("NeRF render size, device", f"{qc.get('render_width', '?')}x{qc.get('render_height', '?')}, "
                                          f"{qc.get('device', '?')}"),
             ("NeRF time", f"{_fmt(qc.get('seconds'))} s over {len(rounds)} round(s)")]
    ax.set_title("SfM (COLMAP) and NeRF", fontsize=11)
    for n, (name, value) in enumerate(lines):
        ax.text(0.02, 0.95 - n * 0.072, name, transform=ax.transAxes, fontsize=9, va="top")
        ax.text(0.55, 0.95 - n * 0.072, value, transform=ax.transAxes, fontsize=9, va="top", family="monospace")


def _registration_panel(ax, reg: dict, side: str) -> list[str]:
    """Per landmark the registration residual and the leave-one-out TRE, with the FRE; returns the labels."""
    lm = reg.get("landmarks") or {}
    residuals = reg.get("final_residuals_mm") or lm.get("residuals_mm") or {}
    tre = lm.get("loo_tre_mm") or {}
    labels = list(residuals) or list(tre)
    if labels:
        x = np.arange(len(labels))
        width = 0.38
        ax.bar(x - width / 2, [residuals.get(k, np.nan) for k in labels], width, label="residual (fit)")
        ax.bar(x + width / 2, [np.nan if tre.get(k) is None else tre[k] for k in labels], width,
               label="leave-one-out TRE")
        fre = reg.get("fre_mm", lm.get("fre_mm"))
        if fre is not None:
            ax.axhline(fre, color="k", ls="--", lw=1, label=f"FRE {fre:.2f} mm (RMS)")
        ax.set_xticks(x)
        ax.set_xticklabels([k.removeprefix(f"{side}_") for k in labels], rotation=30, ha="right", fontsize=8)
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no landmark residuals in register_report.json", transform=ax.transAxes,
                ha="center")
    scale = reg.get("scale")
    ax.set(ylabel="distance (mm)", title=f"registration ({reg.get('mode', '?')}, {len(labels)} landmarks"
                                         + (f", scale {scale:.3g} mm/unit)" if scale is not None else ")"))
    ax.grid(alpha=0.3, axis="y")
    return labels


def recon_qc_figure(
    nerf_qc: PathLike,
    sfm_report: PathLike,
    register_report: PathLike,
    out: PathLike,
    *,
    specimen: str = "",
    interval: str = "",
    side: str = "",
    dpi: int = 150,
) -> dict[str, Any]:
    """Quality of one reconstruction: NeRF rounds, SfM numbers, registration residuals and LOO TRE.

    Panels: train and held-out PSNR per NeRF round; the median relative depth change between rounds
    (the convergence test, with its tolerance) and, where ``qc.json`` has them, the median depth errors
    against truth (``*depth_error*`` keys: relative in %, ``*_mm`` in mm); the SfM report's numbers; and
    per landmark the registration residual and the leave-one-out TRE, with the FRE.

    Parameters
    ----------
    nerf_qc, sfm_report, register_report
        ``nerf/qc.json``, ``sfm/sfm_report.json`` and ``register_report.json`` (or their folders).

    Returns
    -------
    dict
        ``path``, ``rounds`` (the round numbers drawn), ``depth_error_keys`` found and ``landmarks``.
    """
    qc = _load_json(nerf_qc, "NeRF qc")
    sfm = _load_json(sfm_report, "SfM report")
    reg = _load_json(register_report, "registration report")
    rounds = qc.get("rounds") or []
    if not rounds:
        raise VictError(f"{nerf_qc}: the NeRF qc has no rounds; rerun the nerf stage")
    r = [int(e.get("round", n)) for n, e in enumerate(rounds)]

    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(12, 8.5))
    _psnr_panel(axes[0, 0], rounds, r)
    keys = _depth_panel(axes[0, 1], qc, rounds, r)
    _numbers_panel(axes[1, 0], qc, sfm, rounds)
    labels = _registration_panel(axes[1, 1], reg, side)
    fig.suptitle(f"{specimen} {interval} {side}: reconstruction quality", fontsize=12)
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    save_figure(plt, fig, out, dpi)
    return {"path": str(out), "rounds": r, "depth_error_keys": keys, "landmarks": labels}
