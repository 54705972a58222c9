"""The study's configuration: config.yaml and the specimen sheet, validated.

Used by the Snakefile (``rules/common.smk``) and by tests. Validation runs
:func:`snakemake.utils.validate` against the JSON schemas in
``config/schemas/`` (which also fill in defaults) and turns a failure into one
:class:`~vict.errors.VictError` line that names the key or the sheet cell.
Real specimens' files are checked here too, so a missing file stops the run
before any job starts.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vict.errors import VictError

__all__ = ["INTERVALS", "SIDES", "SERIES_COLUMNS", "Specimen", "Study", "load_study", "validate_config", "read_sheet",
           "find_ct", "check_series"]

log = logging.getLogger(__name__)

INTERVALS = ("maxillary", "ethmoid", "complete")
"""Post-operative intervals in surgical order (docs/design.md §1); `pre` is the pCT."""
SIDES = ("L", "R")

_CT_SUFFIXES = (".nrrd", ".nii.gz", ".nii")


@dataclass(frozen=True)
class Specimen:
    """One row of the specimen sheet, with defaults applied."""

    id: str
    source: str
    seed: int | None
    path: Path | None
    preset: str
    sides: tuple[str, ...]
    intervals: tuple[str, ...]
    series: dict[str, str] = field(default_factory=dict)
    """SeriesInstanceUID to read per CT (``pct``, ``ct_<interval>``), from the sheet's ``*_series`` columns."""

    @property
    def synthetic(self) -> bool:
        return self.source == "synthetic"

    def series_uid(self, ct: str) -> str | None:
        """The series to read from CT ``ct`` (``pct`` or ``ct_<interval>``); None: its folder holds one."""
        return self.series.get(ct)


@dataclass(frozen=True)
class Study:
    """The validated study: config (with defaults) and specimens in sheet order."""

    config: dict[str, Any]
    specimens: dict[str, Specimen]
    awaiting_landmarks: frozenset[tuple[str, str, str]] = frozenset()
    """Data cases (specimen, interval, side) without landmarks on the reconstruction, when ``register:
    automatic`` is false: the run stops them after the reconstruction and writes a template to place."""

    def cases(self) -> list[tuple[str, str, str]]:
        """Every (specimen, interval, side) of the study, in sheet and surgical order."""
        return [(s.id, i, side) for s in self.specimens.values() for i in s.intervals for side in s.sides]


def _schema_error_line(exc: Exception, what: str) -> str:
    """One line from a snakemake WorkflowError that wraps a jsonschema ValidationError."""
    import jsonschema

    candidates = [*getattr(exc, "args", ()), exc.__context__, exc.__cause__]
    inner = next((a for a in candidates if isinstance(a, jsonschema.ValidationError)), None)
    if inner is None:
        return f"{what}: {exc}"
    where = ".".join(str(p) for p in inner.absolute_path) or "(top level)"
    return f"{what}: key {where!r}: {inner.message}"


def validate_config(config: dict[str, Any], schema: str | Path) -> dict[str, Any]:
    """Validate ``config`` in place against ``schema``, filling in defaults; return it."""
    from snakemake.exceptions import WorkflowError
    from snakemake.utils import validate

    try:
        validate(config, str(schema))
    except WorkflowError as exc:
        raise VictError(_schema_error_line(exc, "config") + "; see config/config.yaml for the allowed keys") from None
    return config


def read_sheet(path: str | Path, schema: str | Path):
    """Read and validate the specimen sheet (TSV) into a DataFrame of plain values."""
    import pandas as pd
    from snakemake.exceptions import WorkflowError
    from snakemake.utils import validate

    path = Path(path)
    if not path.is_file():
        raise VictError(f"specimen sheet {path} not found; set `specimens:` in the config to an existing TSV")
    sheet = pd.read_csv(path, sep="\t", dtype=str, keep_default_na=False, comment="#")
    sheet = sheet.apply(lambda col: col.str.strip())
    if "specimen" not in sheet.columns:
        raise VictError(f"specimen sheet {path}: no `specimen` column; the header must name the columns (tab-separated)")
    dup = sheet["specimen"][sheet["specimen"].duplicated()].tolist()
    if dup:
        raise VictError(f"specimen sheet {path}: specimen ids must be unique, repeated: {', '.join(dup)}")
    records = []
    for row_no, rec in enumerate(sheet.to_dict("records"), start=2):
        rec = {k: v for k, v in rec.items() if v != ""}
        if "seed" in rec:
            try:
                rec["seed"] = int(rec["seed"])
            except ValueError:
                raise VictError(f"specimen sheet {path}, line {row_no}, column 'seed': {rec['seed']!r} is not an integer") from None
        records.append(rec)
    frame = pd.DataFrame.from_records(records)
    for row_no, rec in enumerate(records, start=2):
        try:
            validate(pd.DataFrame([rec]), str(schema), set_default=False)
        except WorkflowError as exc:
            raise VictError(_schema_error_line(exc, f"specimen sheet {path}, line {row_no} ({rec.get('specimen', '?')})")) from None
    return frame


def find_ct(folder: str | Path, name: str) -> Path | None:
    """``folder/name`` as a DICOM folder or ``name.nrrd`` / ``.nii.gz``; None when absent."""
    folder = Path(folder)
    if (folder / name).is_dir():
        return folder / name
    for suffix in _CT_SUFFIXES:
        if (folder / f"{name}{suffix}").is_file():
            return folder / f"{name}{suffix}"
    return None


def _find_video(folder: Path, interval: str, side: str) -> Path | None:
    video = folder / f"video_{interval}_{side}.mp4"
    frames = folder / f"frames_{interval}_{side}"
    return video if video.is_file() else frames if frames.is_dir() else None


SERIES_COLUMNS = ("pct", "ct_maxillary", "ct_ethmoid", "ct_complete")
"""The CTs whose series the sheet can name, each in a column ``<ct>_series``."""


def check_series(folder: Path, ct: str, series_uid: str | None, where: str) -> None:
    """Refuse a DICOM folder that holds several series when the sheet names none, or lacks the one it names.

    The error lists the series found (UID, description, slices) and says which sheet column picks one.
    A volume file (.nrrd, .nii.gz) holds one image; naming a series for it is an error too.
    """
    column = f"{ct}_series"
    if not folder.is_dir():
        if series_uid is not None:
            raise VictError(f"{where}: `{column}` names series {series_uid}, but {folder} is a volume file, "
                            "not a DICOM folder; leave the cell empty")
        return
    from vict.io.dicom_series import scan_folder

    found = scan_folder(folder)
    listing = "; ".join(f"{s.uid} ({s.description or 'no description'}, {len(s.files)} slices)"
                        for s in found.values())
    if series_uid is None and len(found) > 1:
        raise VictError(f"{where}: {folder} holds {len(found)} DICOM series: {listing}. Name the one to use "
                        f"in the sheet's `{column}` column, or move the others out")
    if series_uid is not None and series_uid not in found:
        raise VictError(f"{where}: `{column}` names series {series_uid}, which {folder} does not hold; "
                        f"it holds: {listing}")


def check_data_specimen(spec: Specimen) -> None:
    """Raise :class:`VictError` naming the first file a real specimen lacks (docs/design.md §4)."""
    assert spec.path is not None
    where = f"specimen {spec.id!r} (path {spec.path})"
    if not spec.path.is_dir():
        raise VictError(f"{where}: folder not found; fix `path` in the specimen sheet")
    pct = find_ct(spec.path, "pct")
    if pct is None:
        raise VictError(f"{where}: no pCT; expected {spec.path / 'pct'}/ (DICOM) or pct.nrrd / pct.nii.gz")
    check_series(pct, "pct", spec.series_uid("pct"), where)
    for interval in spec.intervals:
        ct = find_ct(spec.path, f"ct_{interval}")
        if ct is not None:
            check_series(ct, f"ct_{interval}", spec.series_uid(f"ct_{interval}"), where)
        elif spec.series_uid(f"ct_{interval}") is not None:
            raise VictError(f"{where}: `ct_{interval}_series` names a series but there is no "
                            f"{spec.path / f'ct_{interval}'}/ (or .nrrd / .nii.gz)")
    if not (spec.path / "landmarks_ct.fcsv").is_file():
        raise VictError(f"{where}: {spec.path / 'landmarks_ct.fcsv'} not found; place the CT landmarks in 3D Slicer and save them there")
    for interval in spec.intervals:
        for side in spec.sides:
            if _find_video(spec.path, interval, side) is None:
                raise VictError(f"{where}: no video for {interval} {side}; expected video_{interval}_{side}.mp4 "
                                f"or frames_{interval}_{side}/, or narrow the row's `intervals`/`sides`")
    intrinsics = spec.path / "intrinsics.json"
    if intrinsics.is_file():
        from vict.recon.sfm import read_intrinsics

        read_intrinsics(intrinsics)  # a wrong key fails here, before any job, naming the file and the key
    else:
        log.warning("%s: no %s; SfM will estimate one camera for all frames (sfm_report.json says "
                     "\"camera\": \"estimated\"); give the endoscope's calibration for a fixed camera",
                     where, intrinsics)


def landmarks_rec_file(spec: Specimen, interval: str, side: str) -> Path | None:
    """A data specimen's landmarks on the reconstruction of one case (.fcsv, else .mrk.json); None if absent."""
    assert spec.path is not None
    for suffix in (".fcsv", ".mrk.json"):
        path = spec.path / f"landmarks_rec_{interval}_{side}{suffix}"
        if path.is_file():
            return path
    return None


def template_path(spec_id: str, interval: str, side: str, results: str = "results") -> str:
    """Where the workflow writes a case's landmark template (rule landmarks_template)."""
    return f"{results}/recon/{spec_id}/{interval}_{side}/landmarks_rec_template.mrk.json"


def plan_landmarks(spec: Specimen, automatic: bool) -> set[tuple[str, str, str]]:
    """Warn about every case of a data specimen without landmarks on its reconstruction, saying what happens.

    Returns the cases that wait for landmarks (none when ``automatic``: those are registered without).
    """
    waiting = set()
    for interval in spec.intervals:
        for side in spec.sides:
            if landmarks_rec_file(spec, interval, side) is not None:
                continue
            missing = spec.path / f"landmarks_rec_{interval}_{side}.fcsv"
            if automatic:
                log.warning("specimen %r, %s %s: no %s; registering it without landmarks (register: automatic "
                            "is true): checked against the pCT, but less accurate than landmarks; the report "
                            "says \"method\": \"automatic\"", spec.id, interval, side, missing)
            else:
                log.warning("specimen %r, %s %s: no %s; the run stops this case after its reconstruction and "
                            "writes %s: place its points on fuse/recon.stl in 3D Slicer and save them as %s "
                            "(data/README.md), then run again; or set `register: automatic: true`",
                            spec.id, interval, side, missing, template_path(spec.id, interval, side), missing)
                waiting.add((spec.id, interval, side))
    return waiting


def load_study(config: dict[str, Any], basedir: str | Path) -> Study:
    """Validate ``config`` and its specimen sheet (paths relative to ``basedir``) into a :class:`Study`."""
    basedir = Path(basedir)
    validate_config(config, basedir / "config/schemas/config.schema.yaml")
    sheet_path = Path(config["specimens"])
    sheet_path = sheet_path if sheet_path.is_absolute() else basedir / sheet_path
    sheet = read_sheet(sheet_path, basedir / "config/schemas/specimens.schema.yaml")
    specimens: dict[str, Specimen] = {}
    waiting: set[tuple[str, str, str]] = set()
    for rec in sheet.to_dict("records"):
        def cell(key, rec=rec):
            value = rec.get(key)
            return None if value is None or (isinstance(value, float) and value != value) else value

        sides = tuple(cell("sides").split(",")) if cell("sides") else tuple(config["sides"])
        intervals = tuple(cell("intervals").split(",")) if cell("intervals") else tuple(config["intervals"])
        intervals = tuple(i for i in INTERVALS if i in intervals)  # surgical order, whatever the cell's
        path = cell("path")
        if path is not None:
            path = Path(path)
            path = path if path.is_absolute() else basedir / path
        seed = cell("seed")
        series = {ct: str(cell(f"{ct}_series")) for ct in SERIES_COLUMNS if cell(f"{ct}_series")}
        spec = Specimen(id=rec["specimen"], source=rec["source"], seed=None if seed is None else int(seed),
                        path=path, preset=cell("preset") or config["simulate"]["preset"],
                        sides=sides, intervals=intervals, series=series)
        if spec.synthetic and series:
            raise VictError(f"specimen sheet {sheet_path}, specimen {spec.id!r}: `*_series` columns are for "
                            "data specimens; a synthetic specimen's CTs hold one series each")
        if not spec.synthetic:
            check_data_specimen(spec)
            waiting |= plan_landmarks(spec, bool(config["register"]["automatic"]))
        specimens[spec.id] = spec
    if not specimens:
        raise VictError(f"specimen sheet {sheet_path} has no rows; add one row per specimen")
    return Study(config=config, specimens=specimens, awaiting_landmarks=frozenset(waiting))
