# Sheet, config validation, input functions and wildcard constraints.
from pathlib import Path

from vict.config import find_ct, landmarks_rec_file, load_study, template_path
from vict.errors import VictError
from vict.provenance import config_hash

try:
    STUDY = load_study(config, workflow.basedir)
except VictError as exc:
    raise WorkflowError(f"vict: error: {exc}") from None

SPECIMENS = STUDY.specimens
SYNTHETIC = [s.id for s in SPECIMENS.values() if s.synthetic]
RESULTS = "results"
ALL_INTERVALS = ("maxillary", "ethmoid", "complete")


def _alternation(values):
    return "|".join(sorted(values)) if values else "(?!x)x"


wildcard_constraints:
    specimen=_alternation(SPECIMENS),
    synthetic=_alternation(SYNTHETIC),
    interval=_alternation(ALL_INTERVALS),
    side="L|R",


def specimen_root(specimen):
    """Input folder of a specimen: the simulator's output or the sheet's `path`."""
    spec = SPECIMENS[specimen]
    return f"{RESULTS}/specimens/{specimen}" if spec.synthetic else str(spec.path)


def _existing_ct(root, name):
    """``root/name`` as the DICOM folder, .nrrd or .nii.gz that exists (the folder name when none does)."""
    found = find_ct(root, name)
    return str(found) if found is not None else f"{root}/{name}"


def pct(wildcards):
    """The pCT of a specimen (DICOM folder, or pct.nrrd / pct.nii.gz for real specimens)."""
    spec = SPECIMENS[wildcards.specimen]
    root = specimen_root(spec.id)
    return f"{root}/pct" if spec.synthetic else _existing_ct(root, "pct")


def interval_cts(wildcards):
    """Ground-truth interval CTs of a specimen's intervals (those a real specimen has)."""
    spec = SPECIMENS[wildcards.specimen]
    root = specimen_root(spec.id)
    if spec.synthetic:
        return [f"{root}/ct_{i}" for i in spec.intervals]
    return [p for p in (_existing_ct(root, f"ct_{i}") for i in spec.intervals) if Path(p).exists()]


def videos(wildcards):
    """Every video (or frames folder) of a specimen's intervals and sides."""
    spec = SPECIMENS[wildcards.specimen]
    return [_video_path(spec, interval, side) for interval in spec.intervals for side in spec.sides]


def _video_path(spec, interval, side):
    """A real specimen's frames folder when it has one, else its video."""
    frames = f"{specimen_root(spec.id)}/frames_{interval}_{side}"
    if not spec.synthetic and Path(frames).is_dir():
        return frames
    return f"{specimen_root(spec.id)}/video_{interval}_{side}.mp4"


# Reconstruction (rules/recon.smk)

RECON = f"{RESULTS}/recon/{{specimen}}/{{interval}}_{{side}}"


def video_of(wildcards):
    """The video (or frames folder) of one interval and side."""
    return _video_path(SPECIMENS[wildcards.specimen], wildcards.interval, wildcards.side)


def intrinsics_of(wildcards):
    """intrinsics.json of a specimen when it has one (synthetic specimens always do)."""
    spec = SPECIMENS[wildcards.specimen]
    path = f"{specimen_root(spec.id)}/intrinsics.json"
    return [path] if spec.synthetic or Path(path).is_file() else []


# Registration, update and evaluation (rules/update.smk)


def _recon(wc, what):
    return f"{RESULTS}/recon/{wc.specimen}/{wc.interval}_{wc.side}/{what}"


def landmarks_rec(wc):
    """Landmarks on the reconstruction: placed by the simulator's stand-in, or the specimen's own file."""
    if SPECIMENS[wc.specimen].synthetic:
        return [_recon(wc, "landmarks_rec.fcsv")]
    own = landmarks_rec_file(SPECIMENS[wc.specimen], wc.interval, wc.side)
    if own is not None:
        return [str(own)]
    if config["register"]["automatic"]:
        return []  # registered without landmarks (scripts/register.py)
    # asked for anyway (a target by hand): Snakemake names the missing file
    return [f"{specimen_root(wc.specimen)}/landmarks_rec_{wc.interval}_{wc.side}.fcsv"]


def awaiting_landmarks(specimen, interval, side=None):
    """Whether a case waits for landmarks to be placed; without `side`, whether the interval's update does:
    a side of it waits, or (sequential chain) a side of an earlier interval whose viCT it updates."""
    if side:
        return (specimen, interval, side) in STUDY.awaiting_landmarks
    spec = SPECIMENS[specimen]
    k = spec.intervals.index(interval)
    upto = spec.intervals[: k + 1] if config["update"]["chain"] == "sequential" else [interval]
    return any((specimen, i, s) in STUDY.awaiting_landmarks for i in upto for s in spec.sides)


def series_of(ct):
    """A params function: the SeriesInstanceUID the sheet names for CT `ct` of the case's specimen (or None).

    `ct` is "pct", "interval" (the case's interval CT) or "source" (what the update reads: the pCT, or the
    previous viCT, which holds one series)."""

    def series(wc):
        spec = SPECIMENS[wc.specimen]
        if ct == "source":
            return spec.series_uid("pct") if update_source(wc) == pct(wc) else None
        return spec.series_uid(f"ct_{wc.interval}" if ct == "interval" else ct)

    return series


def update_source(wc):
    """The volume an interval updates: the previous interval's viCT (sequential) or the pCT."""
    spec = SPECIMENS[wc.specimen]
    k = spec.intervals.index(wc.interval)
    if config["update"]["chain"] == "sequential" and k > 0:
        return f"{RESULTS}/update/{wc.specimen}/{spec.intervals[k - 1]}/vict"
    return pct(wc)


def rescan_truth(wc):
    spec = SPECIMENS[wc.specimen]
    return [f"{RESULTS}/specimens/{spec.id}/truth"] if spec.synthetic else []


def interval_ct(wc):
    spec = SPECIMENS[wc.specimen]
    root = specimen_root(spec.id)
    return f"{root}/ct_{wc.interval}" if spec.synthetic else _existing_ct(root, f"ct_{wc.interval}")


def all_targets():
    """Everything `rule all` asks for, built from the config."""
    targets = []
    for spec in SPECIMENS.values():
        targets += [
            f"{RESULTS}/figures/{spec.id}/ct_slices.png",
            f"{RESULTS}/figures/{spec.id}/video_montage.png",
        ]
    for s, i, side in STUDY.cases():
        spec = SPECIMENS[s]
        if awaiting_landmarks(s, i, side):  # reconstruct, and write the landmarks to place (plan_landmarks)
            targets.append(template_path(s, i, side, RESULTS))
            continue
        if awaiting_landmarks(s, i):  # the update needs both sides (and, sequential, the earlier viCTs)
            targets.append(f"{RESULTS}/register/{s}/{i}_{side}")
            continue
        has_ct = spec.synthetic or Path(_existing_ct(specimen_root(s), f"ct_{i}")).exists()
        # metrics where an interval CT exists to compare with; else the viCT itself
        targets.append(f"{RESULTS}/metrics/{s}/{i}_{side}.json" if has_ct else f"{RESULTS}/update/{s}/{i}/vict")
    return targets


# Targets of rule all beyond the metrics (rules/qc.smk, rules/case_figures.smk) and per-case inputs of the
# summary (rules/aggregate.smk).


def qc_targets():
    """One QC report per synthetic specimen x interval x side of the study."""
    return [f"{RESULTS}/qc/{s}/{i}_{side}.json" for s, i, side in STUDY.cases() if SPECIMENS[s].synthetic]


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
    """The per-case figures of the default target (QC per interval x side, update and comparison per interval)."""
    targets = []
    for s, i, side in STUDY.cases():
        if awaiting_landmarks(s, i):  # not registered yet: nothing to draw past the reconstruction
            continue
        targets.append(f"{RESULTS}/figures/{s}/{i}_{side}_qc.png")
        targets.append(f"{RESULTS}/figures/{s}/{i}_update_rays.png")
        if _has_interval_ct(s, i):
            targets.append(f"{RESULTS}/figures/{s}/{i}_comparison.png")
    return list(dict.fromkeys(targets))


def case_outputs(s, i, side):
    """One case's outputs in this run, by kind (sfm, fuse, register, update); None where it waits for landmarks."""
    return {
        "sfm": f"{RESULTS}/recon/{s}/{i}_{side}/sfm",
        "fuse": f"{RESULTS}/recon/{s}/{i}_{side}/fuse",
        "register": None if awaiting_landmarks(s, i, side) else f"{RESULTS}/register/{s}/{i}_{side}",
        "update": None if awaiting_landmarks(s, i) else f"{RESULTS}/update/{s}/{i}/removed.nrrd",
    }


def _case_inputs(kind):
    """Per case of the study, the output `kind` (sfm, fuse, register, update) that case has in this run."""
    return [p for p in (case_outputs(*case)[kind] for case in STUDY.cases()) if p is not None]


def case_summary_files():
    """(Called once the rules are defined.) Per case, the case and the paths of its outputs and benchmark files in this run (None: not made)."""
    rows = []
    for s, i, side in STUDY.cases():
        outputs = case_outputs(s, i, side)
        bench = {
            step: getattr(rules, step).benchmark.format(specimen=s, interval=i, side=side)
            for step in ("frames", "sfm", "nerf", "fuse")
        }
        if outputs["update"] is not None:
            bench["update"] = rules.update.benchmark.format(specimen=s, interval=i)
        rows.append({"case": [s, i, side], **outputs, "benchmarks": bench})
    return rows
