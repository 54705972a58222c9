# Sheet, config validation, input functions and wildcard constraints.
from pathlib import Path

from vict.config import load_study
from vict.errors import VictError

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
    for candidate in (f"{root}/{name}", f"{root}/{name}.nrrd", f"{root}/{name}.nii.gz", f"{root}/{name}.nii"):
        if SPECIMENS and Path(candidate).exists():
            return candidate
    return f"{root}/{name}"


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
    root = specimen_root(spec.id)
    out = []
    for interval in spec.intervals:
        for side in spec.sides:
            video = f"{root}/video_{interval}_{side}.mp4"
            frames = f"{root}/frames_{interval}_{side}"
            out.append(frames if not spec.synthetic and Path(frames).is_dir() else video)
    return out


def all_targets():
    """Everything `rule all` asks for, built from the config."""
    targets = []
    for spec in SPECIMENS.values():
        targets += [
            f"{RESULTS}/figures/{spec.id}/ct_slices.png",
            f"{RESULTS}/figures/{spec.id}/video_montage.png",
        ]
    targets += [f"{RESULTS}/recon/{s}/{i}_{side}/sfm" for s, i, side in STUDY.cases()]
    return targets
