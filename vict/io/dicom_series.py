"""Reading one CT series from a DICOM folder: selection, slice order, checks, pixels.

The geometry comes from the headers, not from a library's guess: slices are
ordered by the projection of ImagePositionPatient (IPP) on the slice normal
``n = row x col`` (the two ImageOrientationPatient (IOP) vectors), and the
steps between them are checked before any pixel is read:

- a gap close to a whole multiple (>= 2) of the typical step is a missing
  slice, and is refused;
- steps that differ from the median by more than 1 % (and 0.01 mm) are uneven:
  the series is resampled onto a uniform grid at the median step, linearly
  along the normal, with a warning; steps that are not within half a median
  step of it ("wildly" uneven) are refused;
- IPP offsets with a component in the slice plane are a gantry tilt (a
  sheared grid): the series is resampled onto the orthogonal grid spanned by
  row, col and n, with a warning. Each output voxel is linear between the two
  acquired planes around it, each plane sampled bilinearly at the point's
  projection along n; samples outside an acquired plane read -1000 HU (air).
  The output's in-plane footprint is the middle slice's, which keeps the lost
  margin symmetric.

Both resamplings are exact for HU fields linear in position (the tests check
that); output HU are then float32. HU = stored * RescaleSlope + RescaleIntercept,
slice by slice. A series without RescaleSlope/Intercept is read as slope 1,
intercept 0 only when its values look like HU (some voxel <= -500 HU, air,
and none below -3100), else refused: unsigned raw values would otherwise pass
as HU shifted by about +1024.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vict.errors import VictError

__all__ = ["SeriesInfo", "DicomVolume", "scan_folder", "read_dicom_series", "META_KEYWORDS"]

log = logging.getLogger(__name__)

#: DICOM attributes kept in ``CT.meta``: what a derived series needs to stay in the same
#: patient, study and frame of reference, plus a description of the source.
META_KEYWORDS = (
    "PatientName", "PatientID", "PatientBirthDate", "PatientSex", "PatientAge",
    "StudyInstanceUID", "StudyID", "StudyDate", "StudyTime", "StudyDescription",
    "AccessionNumber", "ReferringPhysicianName", "FrameOfReferenceUID",
    "PositionReferenceIndicator", "SeriesInstanceUID", "SeriesNumber", "SeriesDescription",
    "Modality", "Manufacturer", "ManufacturerModelName", "InstitutionName", "BodyPartExamined",
    "PatientPosition", "KVP", "ConvolutionKernel", "SliceThickness", "SOPClassUID",
)

_UNEVEN_REL = 0.01
_UNEVEN_ABS_MM = 0.01
_TILT_TOL_MM = 0.01
_AIR_HU = -1000.0
_DEFER_BYTES = 4096
_PIXEL_DATA = 0x7FE00010


@dataclass(frozen=True)
class SeriesInfo:
    """One series found in a folder (headers only)."""

    uid: str
    description: str
    modality: str
    patient_id: str
    files: tuple[Path, ...]
    headers: tuple[Any, ...] = field(default=(), repr=False, compare=False)


@dataclass
class DicomVolume:
    """A series read into HU, with geometry as ITK defines it (x(i) = o + D diag(s) i).

    ``hu`` is indexed [z, y, x]; ``spacing`` and ``origin`` are (x, y, z) in mm, LPS;
    ``direction`` has the row, column and slice-normal unit vectors as its columns.
    """

    hu: np.ndarray
    spacing: tuple[float, float, float]
    origin: tuple[float, float, float]
    direction: np.ndarray
    meta: dict[str, Any]


def _is_image(ds: Any) -> bool:
    return "ImagePositionPatient" in ds and "ImageOrientationPatient" in ds and "Rows" in ds


def scan_folder(folder: Path) -> dict[str, SeriesInfo]:
    """Read every file's header under ``folder`` (recursively) and group images by series.

    Files that are not DICOM are skipped; DICOM files without image geometry
    (DICOMDIR, reports) are skipped too. A DICOM file that cannot be parsed is
    a :class:`VictError`.
    """
    import pydicom
    from pydicom.errors import InvalidDicomError

    groups: dict[str, list[tuple[Path, Any]]] = {}
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        try:
            # Large values (the pixels) are skipped but located, so reading them later costs no
            # second parse of the header.
            ds = pydicom.dcmread(path, defer_size=_DEFER_BYTES)
        except InvalidDicomError:
            continue
        except Exception as exc:  # truncated or garbled header of a real DICOM file
            raise VictError(f"{path}: unreadable DICOM header ({exc}); remove or replace the file") from exc
        if not _is_image(ds):
            continue
        groups.setdefault(str(ds.get("SeriesInstanceUID", "")), []).append((path, ds))
    if not groups:
        raise VictError(f"{folder}: no DICOM image files found; give a folder with one CT series, "
                        "or a .nrrd / .nii.gz volume")
    series = {}
    for uid, items in groups.items():
        ds0 = items[0][1]
        series[uid] = SeriesInfo(uid=uid, description=str(ds0.get("SeriesDescription", "")),
                                 modality=str(ds0.get("Modality", "")),
                                 patient_id=str(ds0.get("PatientID", "")),
                                 files=tuple(p for p, _ in items), headers=tuple(ds for _, ds in items))
    return series


def _select(folder: Path, series: dict[str, SeriesInfo], series_uid: str | None) -> SeriesInfo:
    if series_uid is not None:
        if series_uid not in series:
            raise VictError(f"{folder}: no series with SeriesInstanceUID {series_uid}; "
                            f"present: {', '.join(series)}")
        return series[series_uid]
    if len(series) > 1:
        listing = "; ".join(f"{s.uid} ({s.description or 'no description'}, {len(s.files)} slices)"
                            for s in series.values())
        raise VictError(f"{folder}: holds {len(series)} DICOM series: {listing}. Pass the one to use "
                        "as series_uid (the sheet's `<ct>_series` column in the study, --series or --pct-series "
                        "on the command line), or move the others out")
    return next(iter(series.values()))


def _floats(ds: Any, keyword: str, path: Path, n: int) -> np.ndarray:
    from pydicom.datadict import tag_for_keyword

    try:
        elem = ds.get_item(tag_for_keyword(keyword))
        if elem is not None and elem.is_raw:  # the DS text as stored: pydicom's conversion costs 10x
            values = np.array([float(v) for v in elem.value.split(b"\\")], dtype=float)
        else:
            values = np.array([float(v) for v in ds[keyword].value], dtype=float)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise VictError(f"{path}: missing or invalid {keyword}; the slice has no usable geometry") from exc
    if values.shape != (n,) or not np.all(np.isfinite(values)):
        raise VictError(f"{path}: {keyword} should hold {n} numbers, got {list(values)}")
    return values


def _close(a: np.ndarray, b: np.ndarray, atol: float) -> bool:
    """``np.allclose(a, b, atol=atol)`` (rtol 1e-5) at a tenth of its cost, once per slice."""
    return bool(np.all(np.abs(a - b) <= atol + 1e-5 * np.abs(b)))


def _meta(ds: Any, files: Sequence[Path], sop_uids: list[str]) -> dict[str, Any]:
    meta: dict[str, Any] = {}
    for kw in META_KEYWORDS:
        if kw in ds and ds[kw].value is not None:
            value = ds[kw].value
            meta[kw] = str(value) if not isinstance(value, (int, float)) else value
    meta["SOPInstanceUIDs"] = sop_uids
    meta["files"] = [str(p) for p in files]
    return meta


def read_dicom_series(folder: str | Path, *, series_uid: str | None = None) -> DicomVolume:
    """Read one CT series from ``folder`` into HU and orthogonal-grid geometry.

    Parameters
    ----------
    folder
        A folder of DICOM files (searched recursively).
    series_uid
        SeriesInstanceUID to read when the folder holds several series.

    Returns
    -------
    DicomVolume
        HU indexed [z, y, x]; ``meta["resampled"]`` says whether the slices
        were resampled (uneven spacing or gantry tilt).
    """
    folder = Path(folder)
    info = _select(folder, scan_folder(folder), series_uid)
    if info.modality != "CT":
        raise VictError(f"{folder}: series {info.uid} has Modality {info.modality or 'missing'!r}, "
                        "not 'CT'; vict needs a CT series (HU values)")
    headers = list(info.headers)
    first = headers[0]
    if int(first.get("NumberOfFrames", 1) or 1) > 1:
        raise VictError(f"{info.files[0]}: multi-frame (enhanced) CT is not supported; "
                        "export the series as one file per slice")
    iop = _floats(first, "ImageOrientationPatient", info.files[0], 6)
    row, col = iop[:3], iop[3:]
    normal = np.cross(row, col)
    if abs(np.linalg.norm(normal) - 1.0) > 1e-3 or abs(row @ col) > 1e-3:
        raise VictError(f"{info.files[0]}: ImageOrientationPatient {list(iop)} is not two orthogonal unit "
                        "vectors")
    pixel_spacing = _floats(first, "PixelSpacing", info.files[0], 2)
    shape = (int(first.Rows), int(first.Columns))
    positions = np.empty((len(headers), 3))
    for k, (path, ds) in enumerate(zip(info.files, headers)):
        if not _close(_floats(ds, "ImageOrientationPatient", path, 6), iop, 1e-4):
            raise VictError(f"{path}: ImageOrientationPatient differs from {info.files[0]}; the series "
                            "mixes orientations (e.g. a localizer); pick or export one stack")
        if (int(ds.Rows), int(ds.Columns)) != shape or not _close(
                _floats(ds, "PixelSpacing", path, 2), pixel_spacing, 1e-6):
            raise VictError(f"{path}: image size or PixelSpacing differs from {info.files[0]}; the "
                            "series mixes image grids")
        positions[k] = _floats(ds, "ImagePositionPatient", path, 3)

    along = positions @ normal
    order = np.argsort(along, kind="stable")
    files = [info.files[k] for k in order]
    headers = [headers[k] for k in order]
    positions, along = positions[order], along[order]
    if len(files) < 2:
        raise VictError(f"{folder}: series {info.uid} has a single slice; a CT volume needs at least 2")
    steps = np.diff(along)
    if np.any(steps < 1e-3):
        k = int(np.argmin(steps))
        raise VictError(f"{folder}: slices {files[k].name} and {files[k + 1].name} share the position "
                        f"{along[k]:.3f} mm along the slice normal; the folder mixes acquisitions: "
                        "keep one of them")
    step = round(float(np.median(steps)), 9)  # drops float noise from the projections, keeps DS precision
    _check_gaps(folder, files, along, steps, step)

    uneven = np.max(np.abs(steps - step)) > max(_UNEVEN_ABS_MM, _UNEVEN_REL * step)
    offsets = positions - positions[len(positions) // 2]
    inplane = offsets - np.outer(offsets @ normal, normal)
    tilted = np.max(np.linalg.norm(inplane - inplane[0], axis=1)) > _TILT_TOL_MM

    slices = _read_pixels(files, headers)
    meta = _meta(headers[0], files, [str(h.get("SOPInstanceUID", "")) for h in headers])
    spacing = (float(pixel_spacing[1]), float(pixel_spacing[0]), step)
    direction = np.column_stack([row, col, normal])
    if not (uneven or tilted):
        meta["resampled"] = False
        return DicomVolume(hu=slices, spacing=spacing, origin=tuple(float(v) for v in positions[0]),
                           direction=direction, meta=meta)

    if uneven:
        log.warning("%s: uneven slice spacing (steps %.4g..%.4g mm); resampling linearly onto a uniform "
                    "%.4g mm grid", folder, steps.min(), steps.max(), step)
    if tilted:
        log.warning("%s: slice positions are sheared in the slice plane (gantry tilt, up to %.3g mm); "
                    "resampling onto an orthogonal grid", folder,
                    float(np.max(np.linalg.norm(inplane, axis=1))))
    # Offsets in pixels of each acquired plane from the middle plane, (rows, columns).
    shift_px = np.column_stack([inplane @ col / pixel_spacing[0], inplane @ row / pixel_spacing[1]])
    hu = _resample(slices, along - along[0], step, shift_px if tilted else None)
    origin = positions[len(positions) // 2] - ((positions[len(positions) // 2] - positions[0]) @ normal) * normal
    meta["resampled"] = True
    return DicomVolume(hu=hu, spacing=spacing, origin=tuple(float(v) for v in origin),
                       direction=direction, meta=meta)


def _check_gaps(folder: Path, files: list[Path], along: np.ndarray, steps: np.ndarray, step: float) -> None:
    ratios = steps / step
    for k, ratio in enumerate(ratios):
        if ratio > 1.5 and abs(ratio - round(ratio)) < 0.2:
            raise VictError(f"{folder}: about {round(ratio) - 1} slice(s) missing between {files[k].name} "
                            f"({along[k]:.3f} mm) and {files[k + 1].name} ({along[k + 1]:.3f} mm along the "
                            f"slice normal; typical step {step:.3f} mm); restore the missing files")
    if ratios.max() > 1.5 or ratios.min() < 0.5:
        raise VictError(f"{folder}: slice steps vary too much to resample safely ({steps.min():.3f} to "
                        f"{steps.max():.3f} mm, median {step:.3f} mm); export the series with uniform spacing")


def _rescale(ds: Any, stored: np.ndarray) -> tuple[np.ndarray, bool]:
    """HU of one slice, and whether the slope/intercept were absent."""
    if "RescaleSlope" not in ds and "RescaleIntercept" not in ds:
        return stored, True
    slope = float(ds.get("RescaleSlope", 1.0))
    intercept = float(ds.get("RescaleIntercept", 0.0))
    if slope == 1.0 and intercept == 0.0 and stored.dtype == np.int16:
        return stored, False  # the common case (and vict's own series): no copy, no widening
    if slope == 1.0 and intercept == round(intercept):
        return stored.astype(np.int32) + int(intercept), False
    return stored.astype(np.float64) * slope + intercept, False


def _stored_pixels(path: Path, ds: Any, out: np.ndarray | None = None) -> np.ndarray:
    """Stored values of one slice; uncompressed 16-bit data is read straight from the file's bytes.

    ``pixel_array`` validates and converts each slice through pydicom's handlers, which cost
    about 5 ms a 512 x 512 slice; the raw view is what it would return for this data. ``ds`` is
    the header :func:`scan_folder` read, whose PixelData value is deferred: its offset is known,
    and the bytes go into ``out`` (a C-contiguous [rows, cols] array) when its dtype matches.
    """
    ts = ds.file_meta.get("TransferSyntaxUID")
    rows, cols = int(ds.Rows), int(ds.Columns)
    elem = ds.get_item(_PIXEL_DATA, keep_deferred=True) if _PIXEL_DATA in ds else None
    deferred = elem is not None and elem.value is None
    # A deferred element's length; 0xFFFFFFFF (undefined) only holds encapsulated (compressed) data.
    n_bytes = 0 if elem is None else elem.length if deferred else len(elem.value or b"")
    if (elem is not None and ts is not None and not ts.is_compressed and not ts.is_deflated
            and ts.is_little_endian and rows * cols * 2 <= n_bytes < 0xFFFFFFFF
            and int(ds.get("BitsAllocated", 0)) == 16 and int(ds.get("SamplesPerPixel", 1)) == 1
            and int(ds.get("NumberOfFrames", 1)) == 1 and int(ds.get("BitsStored", 16)) == 16):
        dtype = np.dtype("<i2" if int(ds.get("PixelRepresentation", 0)) == 1 else "<u2")
        if not deferred:
            return np.frombuffer(elem.value, dtype=dtype, count=rows * cols).reshape(rows, cols)
        dest = out if out is not None and out.dtype == dtype else np.empty((rows, cols), dtype)
        with open(path, "rb") as fh:
            fh.seek(elem.value_tell)
            n_read = fh.readinto(dest.reshape(-1).view(np.uint8))
        if n_read != dest.nbytes:
            raise ValueError(f"the file ends {dest.nbytes - n_read} bytes into the pixels")
        return dest
    return ds.pixel_array


def _read_pixels(files: list[Path], headers: list[Any]) -> np.ndarray:
    """HU of every slice, [z, y, x]; int16 when every value is an integer that fits, else float32."""
    volume = np.empty((len(files), int(headers[0].Rows), int(headers[0].Columns)), dtype=np.int16)
    absent = False
    for k, (path, ds) in enumerate(zip(files, headers)):
        try:
            stored = _stored_pixels(path, ds, out=volume[k] if volume.dtype == np.int16 else None)
        except Exception as exc:  # truncated, garbled or undecodable pixel data
            raise VictError(f"{path}: pixel data could not be decoded ({exc}); the file is corrupted or "
                            "uses an unsupported compression: replace it or export uncompressed") from exc
        if stored.shape != (int(ds.Rows), int(ds.Columns)):
            raise VictError(f"{path}: pixel data has shape {stored.shape}, expected "
                            f"{(int(ds.Rows), int(ds.Columns))}; the file is corrupted")
        hu, missing = _rescale(ds, stored)
        absent |= missing
        if volume.dtype == np.int16 and hu.dtype != np.int16 and not (
                np.issubdtype(hu.dtype, np.integer) and hu.min() >= -32768 and hu.max() <= 32767):
            volume = volume.astype(np.float32)
        if not np.may_share_memory(hu, volume[k]):  # else it was read in place
            volume[k] = hu
    if absent:
        lo, hi = float(volume.min()), float(volume.max())
        if not (lo <= -500 and lo >= -3100):
            raise VictError(f"{files[0].parent}: RescaleSlope/RescaleIntercept are missing and the stored "
                            f"values ({lo:g}..{hi:g}) do not look like HU (no air at about -1000); add the "
                            "rescale attributes or export the series again")
        log.warning("%s: RescaleSlope/Intercept missing; stored values look like HU, read as slope 1, "
                    "intercept 0", files[0].parent)
    return volume


def _resample(slices: np.ndarray, along: np.ndarray, step: float, shift_px: np.ndarray | None) -> np.ndarray:
    """Resample planes at positions ``along`` (mm, increasing, from 0) onto ``0, step, 2 step, ...``.

    ``shift_px[k]`` is plane k's in-plane offset (rows, columns) from the output
    footprint; plane k is sampled at ``index - shift_px[k]`` (bilinear, air outside).
    """
    from scipy import ndimage

    n_out = int(np.floor(along[-1] / step + 1e-6)) + 1
    targets = np.arange(n_out) * step
    upper = np.clip(np.searchsorted(along, targets, side="right"), 1, len(along) - 1)
    lower = upper - 1
    t = np.clip((targets - along[lower]) / (along[upper] - along[lower]), 0.0, 1.0)
    cache: dict[int, np.ndarray] = {}  # the planes of the current interval only

    def plane(k: int) -> np.ndarray:
        if k not in cache:
            for old in [key for key in cache if key < k - 1]:
                del cache[old]
            img = slices[k].astype(np.float64)
            if shift_px is not None and np.any(np.abs(shift_px[k]) > 1e-9):
                img = ndimage.shift(img, shift_px[k], order=1, mode="constant", cval=_AIR_HU)
            cache[k] = img
        return cache[k]

    out = np.empty((n_out, *slices.shape[1:]), dtype=np.float32)
    for j in range(n_out):
        out[j] = (1.0 - t[j]) * plane(int(lower[j])) + t[j] * plane(int(upper[j]))
    return out
