"""CT volumes: read a DICOM series, NRRD or NIfTI; write a DICOM series or NRRD.

Geometry follows DICOM / ITK (docs/design.md §5): the LPS position of voxel index
``i = (x, y, z)`` is ``origin + direction @ diag(spacing) @ i``; arrays are
indexed ``[z, y, x]``.

DICOM series are written with pydicom, one file per slice, as int16 HU with
RescaleSlope 1 / RescaleIntercept 0: SimpleITK, pydicom and :func:`read_ct`
read them back to the same integers and geometry (docs/design.md §9: SimpleITK
double-shifts values that were written pre-shifted).
"""

from __future__ import annotations

import datetime
import logging
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vict.errors import VictError
from vict.fsutil import atomic_dir, atomic_file

__all__ = ["CT", "read_ct", "read_image", "write_ct_dicom", "write_ct_nrrd", "to_sitk", "from_sitk",
           "volume_kind"]

log = logging.getLogger(__name__)

_VOLUME_SUFFIXES = (".nrrd", ".nhdr", ".nii", ".nii.gz", ".mha", ".mhd")
_CT_IMAGE_STORAGE = "1.2.840.10008.5.1.4.1.1.2"


@dataclass
class CT:
    """A CT volume in HU with its physical geometry.

    Attributes
    ----------
    hu
        HU values, float32 or int16, indexed [z, y, x].
    spacing
        Voxel size (x, y, z) in mm.
    origin
        LPS position (x, y, z) of voxel [0, 0, 0] in mm.
    direction
        3x3 matrix whose columns are the LPS directions of the x, y, z index axes.
    meta
        DICOM attributes needed to write a derived series (PatientName, PatientID,
        StudyInstanceUID, FrameOfReferenceUID, SeriesInstanceUID, SOPInstanceUIDs, ...);
        empty for NRRD / NIfTI.
    source
        The path it was read from, if any.
    """

    hu: np.ndarray
    spacing: tuple[float, float, float]
    origin: tuple[float, float, float]
    direction: np.ndarray = field(default_factory=lambda: np.eye(3))
    meta: dict[str, Any] = field(default_factory=dict)
    source: Path | None = None

    @property
    def index_to_lps(self) -> np.ndarray:
        """4x4 matrix mapping homogeneous index (x, y, z, 1) to LPS mm."""
        m = np.eye(4)
        m[:3, :3] = np.asarray(self.direction, float) @ np.diag(self.spacing)
        m[:3, 3] = self.origin
        return m

    def with_values(self, values: np.ndarray) -> CT:
        """A CT with the same geometry and meta and new values (same [z, y, x] shape)."""
        if values.shape != self.hu.shape:
            raise ValueError(f"shape {values.shape} differs from the CT's {self.hu.shape}")
        return CT(hu=values, spacing=self.spacing, origin=self.origin, direction=self.direction,
                  meta=dict(self.meta), source=self.source)


def volume_kind(path: str | os.PathLike) -> str | None:
    """``"dicom"`` for a folder, ``"volume"`` for a NRRD / NIfTI / MetaImage file, else None."""
    p = Path(path)
    if p.is_dir():
        return "dicom"
    return "volume" if p.name.lower().endswith(_VOLUME_SUFFIXES) else None


def to_sitk(ct: CT) -> Any:
    """The CT as a SimpleITK image (values and geometry)."""
    import SimpleITK as sitk

    img = sitk.GetImageFromArray(ct.hu)
    img.SetSpacing([float(v) for v in ct.spacing])
    img.SetOrigin([float(v) for v in ct.origin])
    img.SetDirection([float(v) for v in np.asarray(ct.direction, float).ravel()])
    return img


def from_sitk(img: Any, *, source: Path | None = None) -> CT:
    """A CT from a 3D SimpleITK image; values keep the image's dtype."""
    import SimpleITK as sitk

    if img.GetDimension() != 3 or img.GetNumberOfComponentsPerPixel() != 1:
        raise VictError(f"{source}: expected a 3D scalar volume, got {img.GetDimension()}D with "
                        f"{img.GetNumberOfComponentsPerPixel()} component(s)")
    return CT(hu=sitk.GetArrayFromImage(img), spacing=tuple(img.GetSpacing()), origin=tuple(img.GetOrigin()),
              direction=np.array(img.GetDirection(), float).reshape(3, 3), source=source)


def _has_orientation(reader: Any, path: Path) -> bool:
    keys = set(reader.GetMetaDataKeys())
    name = path.name.lower()
    if name.endswith((".nii", ".nii.gz")):
        codes = [reader.GetMetaData(k) for k in ("qform_code", "sform_code") if k in keys]
        return any(c.strip() not in ("0", "") for c in codes)
    if name.endswith((".nrrd", ".nhdr")):
        return "NRRD_space" in keys or any(k.startswith("NRRD_space directions") for k in keys)
    return True


def read_image(path: str | os.PathLike) -> CT:
    """Read a NRRD / NIfTI / MetaImage volume keeping its values' dtype (masks, label maps).

    A file without orientation information (NIfTI with qform and sform codes 0,
    NRRD without ``space``) gets the identity direction, with a warning.
    """
    import SimpleITK as sitk

    p = Path(path)
    if not p.is_file():
        raise VictError(f"{p}: no such file")
    reader = sitk.ImageFileReader()
    reader.SetFileName(str(p))
    try:
        reader.ReadImageInformation()
        img = reader.Execute()
    except RuntimeError as exc:
        raise VictError(f"{p}: could not read the volume ({str(exc).strip().splitlines()[-1]}); "
                        "the file is corrupted or not NRRD / NIfTI") from exc
    ct = from_sitk(img, source=p)
    if not _has_orientation(reader, p):
        log.warning("%s: no orientation in the header; using the identity direction", p)
        ct.direction = np.eye(3)
    return ct


def read_ct(path: str | os.PathLike, *, series_uid: str | None = None) -> CT:
    """Read a CT: a DICOM series folder, or a .nrrd / .nii.gz (also .nii, .mha) volume.

    Parameters
    ----------
    path
        Folder of DICOM files, or a volume file.
    series_uid
        For a folder holding several series: the SeriesInstanceUID to read.

    Returns
    -------
    CT
        HU indexed [z, y, x] (int16 when integer, else float32), LPS geometry.
        For DICOM, slices are ordered along the slice normal; uneven spacing and
        gantry tilt are resampled (see :mod:`vict.io.dicom_series`).
    """
    p = Path(path)
    kind = volume_kind(p)
    if kind == "dicom":
        from vict.io.dicom_series import read_dicom_series

        vol = read_dicom_series(p, series_uid=series_uid)
        return CT(hu=vol.hu, spacing=vol.spacing, origin=vol.origin, direction=vol.direction, meta=vol.meta,
                  source=p)
    if kind is None or not p.exists():
        raise VictError(f"{p}: not a CT; give a DICOM series folder or a .nrrd / .nii.gz file")
    ct = read_image(p)
    values = ct.hu
    if np.issubdtype(values.dtype, np.integer) and values.min() >= -32768 and values.max() <= 32767:
        ct.hu = values.astype(np.int16, copy=False)
    else:
        ct.hu = values.astype(np.float32, copy=False)
    return ct


def write_ct_nrrd(volume: CT | np.ndarray, path: str | os.PathLike, *, like: CT | None = None) -> Path:
    """Write a volume as .nrrd (or .nii.gz, by suffix) with its geometry, compressed (lossless).

    Parameters
    ----------
    volume
        A CT, or an array indexed [z, y, x] whose geometry is taken from ``like``.
        Boolean arrays are written as uint8 (0/1).
    path
        Output file; written atomically.
    like
        The CT whose geometry an array takes.
    """
    import SimpleITK as sitk

    if isinstance(volume, CT):
        ct = volume
    else:
        if like is None:
            raise ValueError("write_ct_nrrd: an array needs `like=` (a CT giving the geometry)")
        arr = np.asarray(volume)
        ct = like.with_values(arr.view(np.uint8) if arr.dtype == bool else arr)  # bool is one byte, 0 or 1
    img = to_sitk(ct)
    target = Path(path)
    with atomic_file(target) as tmp:
        sitk.WriteImage(img, str(tmp), useCompression=True)
    return target


def _ds(value: float) -> str:
    from pydicom.valuerep import format_number_as_ds

    return format_number_as_ds(float(value) + 0.0)  # + 0.0 turns -0.0 into 0.0


def _integer_hu(hu: np.ndarray) -> np.ndarray:
    if np.issubdtype(hu.dtype, np.integer):
        lo, hi = int(hu.min()), int(hu.max())
        values = hu
    else:
        if not np.all(np.isfinite(hu)):
            raise ValueError("write_ct_dicom: HU values contain NaN or infinity")
        values = np.rint(hu)
        lo, hi = float(values.min()), float(values.max())
    if lo < -32768 or hi > 32767:
        raise ValueError(f"write_ct_dicom: HU range {lo}..{hi} does not fit int16")
    return values.astype("<i2", copy=False)


#: Attributes the Basic Application Level Confidentiality Profile removes (X) or empties (Z) that the
#: writer could otherwise carry over from the source.
_REMOVED_BY_PROFILE = ("PatientAge", "InstitutionName", "ManufacturerModelName", "KVP")
_EMPTIED_BY_PROFILE = ("PatientBirthDate", "PatientSex", "StudyDate", "StudyTime", "AccessionNumber",
                       "ReferringPhysicianName", "StudyID", "StudyDescription")


def _pseudonym(value: str) -> str:
    """12 hex digits of a salted SHA-256: 48 bits, so two patients of one archive practically never share one,
    and short enough for PatientID's 64 characters (LO)."""
    import hashlib

    return hashlib.sha256(f"vict-anonymize:{value}".encode()).hexdigest()[:12].upper()


def _anonymized_identity(ident: dict[str, Any]) -> dict[str, Any]:
    """The identity of :func:`write_ct_dicom` after the Basic Application Level Confidentiality
    Profile (see its ``anonymize``): pseudonyms and UIDs derived one way from the originals."""
    from pydicom.uid import generate_uid

    out = {k: v for k, v in ident.items() if k not in _REMOVED_BY_PROFILE}
    pid = _pseudonym(str(ident.get("PatientID", "")))
    out["PatientName"] = f"ANONYMIZED^{pid}"
    out["PatientID"] = f"VICT-{pid}"
    for kw in _EMPTIED_BY_PROFILE:
        out[kw] = ""
    for kw in ("StudyInstanceUID", "FrameOfReferenceUID"):
        out[kw] = generate_uid(entropy_srcs=["vict-anonymize", str(ident.get(kw, ""))])
    out["KVP"] = ""  # type 2 in the CT Image module: present, empty
    return out


def write_ct_dicom(ct: CT, folder: str | os.PathLike, *, source: CT | None = None,
                   description: str = "vict viCT", series_number: int | None = None,
                   identity: dict[str, Any] | None = None, anonymize: bool = False) -> Path:
    """Write a CT as a DICOM series, one CT Image Storage file per slice.

    Values are written as int16 HU with RescaleSlope 1 and RescaleIntercept 0;
    float input is rounded to the nearest integer HU (values must fit int16).
    Geometry (spacing, origin, direction) round-trips exactly: DS strings carry
    up to 16 characters. The direction's third column should be
    ``row x col`` (a right-handed direction, as :func:`read_ct` returns);
    otherwise a reader recovers the same voxels in the opposite slice order.

    Parameters
    ----------
    ct
        The volume, HU indexed [z, y, x].
    folder
        Output folder (``IM00001.dcm``, ...), replaced atomically.
    source
        The CT this one is derived from (with DICOM ``meta``): the new series keeps
        its patient, study and frame of reference, gets new Series / SOP Instance
        UIDs, ImageType DERIVED\\SECONDARY\\AXIAL, a ReferencedSeriesSequence and a
        DerivationDescription (when the source is a DICOM series), and a
        SourceImageSequence per slice when the source slices map one to one. Without ``source``: a new study and frame of
        reference, ImageType ORIGINAL\\PRIMARY\\AXIAL.
    description
        SeriesDescription.
    series_number
        SeriesNumber; default the source's + 1000, or 1.
    identity
        DICOM keywords overriding the identity (e.g. ``{"PatientName":
        "VICT^SYNTHETIC^s01", "PatientID": "s01", "StudyInstanceUID": ...}``);
        without source or identity the patient is ``VICT^SYNTHETIC`` / ``VICT``.
    anonymize
        Write the series for sharing, after DICOM PS3.15's Basic Application Level
        Confidentiality Profile: patient name and ID become a pseudonym derived from the
        original ID (the same for every series of that patient), birth date, sex, age, dates,
        times, accession number, physicians, institution and station are emptied or removed,
        the study and frame-of-reference UIDs are replaced by UIDs derived from the originals
        (consistent across series, not reversible), references to the source series are
        dropped, and PatientIdentityRemoved / DeidentificationMethod(CodeSequence) say so.
        Geometry and HU are unchanged.

    Returns
    -------
    Path
        The folder.
    """
    from pydicom.uid import generate_uid

    if ct.hu.ndim != 3:
        raise ValueError(f"write_ct_dicom: expected a 3D [z, y, x] array, got shape {ct.hu.shape}")
    values = _integer_hu(ct.hu)
    direction = np.asarray(ct.direction, float)
    spacing = [float(v) for v in ct.spacing]
    origin = np.asarray(ct.origin, float)
    src_meta = dict(source.meta) if source is not None else {}
    now = datetime.datetime.now()
    today, clock = now.strftime("%Y%m%d"), now.strftime("%H%M%S")
    ident = _series_identity(src_meta, identity, today, clock)
    if anonymize:
        ident = _anonymized_identity(ident)
        src_meta = {k: v for k, v in src_meta.items() if k not in ("SeriesInstanceUID", "SOPInstanceUIDs")}
        today = clock = ""

    series_uid = generate_uid()
    if series_number is None:
        series_number = int(src_meta.get("SeriesNumber", 0) or 0) + 1000 if source is not None else 1
    ds = _shared_dataset(ident, values.shape, direction, spacing, derived=source is not None,
                         series_uid=series_uid, series_number=series_number, description=description,
                         date_time=(today, clock), anonymize=anonymize)
    source_sops = list(src_meta.get("SOPInstanceUIDs", []))
    one_to_one = (source is not None and not src_meta.get("resampled", False)
                  and len(source_sops) == values.shape[0] and source.hu.shape == ct.hu.shape)
    has_series_ref = _reference_source_series(ds, src_meta, source_sops, one_to_one, description)

    # The slices share every element but SOP instance, number, position and the references to their
    # source slice. pydicom encodes the shared ones once; the few that vary are encoded here, and each
    # file is the elements in tag order: byte for byte what pydicom.dcmwrite(..., enforce_file_format=
    # True) writes (tests/test_io_ct.py), in a fifth of its time (its per-element checks were most of
    # the update's run).
    if one_to_one and has_series_ref:
        del ds.ReferencedSeriesSequence  # it names each slice's own source instance
    shared = _encoded_elements(ds, ds.SpecificCharacterSet)
    shared_meta = _encoded_elements(_file_meta(), None)
    source_refs = None
    if one_to_one:
        source_refs = (str(src_meta.get("SOPClassUID", _CT_IMAGE_STORAGE)), source_sops,
                       str(src_meta.get("SeriesInstanceUID", "")) if has_series_ref else None)
    target = Path(folder)
    with atomic_dir(target) as tmp:
        _write_slices(tmp, values, shared, shared_meta, origin=origin, direction=direction, spacing=spacing,
                      source_refs=source_refs)
    log.info("wrote %d DICOM slices to %s", values.shape[0], target)
    return target


def _series_identity(src_meta: dict[str, Any], identity: dict[str, Any] | None, today: str,
                     clock: str) -> dict[str, Any]:
    """Patient, study and frame of reference of the new series: defaults (a new study), then the
    source's, then ``identity``'s."""
    from pydicom.uid import generate_uid

    ident: dict[str, Any] = {
        "PatientName": "VICT^SYNTHETIC", "PatientID": "VICT", "PatientBirthDate": "", "PatientSex": "O",
        "StudyInstanceUID": generate_uid(), "StudyID": "1", "StudyDate": today, "StudyTime": clock,
        "AccessionNumber": "", "ReferringPhysicianName": "", "FrameOfReferenceUID": generate_uid(),
        "PositionReferenceIndicator": "", "Manufacturer": "vict", "PatientPosition": "HFS",
        "BodyPartExamined": "HEAD",  # an unpaired part: dciodvfy then wants no Laterality
    }
    for kw in ("PatientName", "PatientID", "PatientBirthDate", "PatientSex", "PatientAge", "StudyInstanceUID",
               "StudyID", "StudyDate", "StudyTime", "StudyDescription", "AccessionNumber",
               "ReferringPhysicianName", "FrameOfReferenceUID", "PositionReferenceIndicator", "Manufacturer",
               "ManufacturerModelName", "InstitutionName", "BodyPartExamined", "PatientPosition", "KVP"):
        if kw in src_meta:
            ident[kw] = src_meta[kw]
    ident.update(identity or {})
    return ident


def _shared_dataset(ident: dict[str, Any], shape_zyx: tuple[int, ...], direction: np.ndarray,
                    spacing: list[float], *, derived: bool, series_uid: str, series_number: int,
                    description: str, date_time: tuple[str, str], anonymize: bool) -> Any:
    """The elements every slice of the series shares: identity, series, geometry, pixel module, window
    and, when anonymized, the de-identification record."""
    from pydicom.dataset import Dataset
    from pydicom.sequence import Sequence

    today, clock = date_time
    ds = Dataset()
    ds.SpecificCharacterSet = "ISO_IR 192"
    ds.SOPClassUID = _CT_IMAGE_STORAGE
    ds.ImageType = ["DERIVED", "SECONDARY", "AXIAL"] if derived else ["ORIGINAL", "PRIMARY", "AXIAL"]
    for kw, value in ident.items():
        setattr(ds, kw, value)
    ds.Modality = "CT"
    ds.SeriesInstanceUID = series_uid
    ds.SeriesNumber = series_number
    ds.SeriesDescription = description
    ds.SeriesDate, ds.SeriesTime = today, clock
    ds.ContentDate, ds.ContentTime = today, clock
    ds.AcquisitionNumber = 1
    ds.PatientOrientation = ""
    ds.KVP = ident.get("KVP", "")  # type 2 in the CT Image module: present, empty when unknown
    ds.ImageOrientationPatient = [_ds(v) for v in (*direction[:, 0], *direction[:, 1])]
    ds.PixelSpacing = [_ds(spacing[1]), _ds(spacing[0])]  # row spacing (y), then column spacing (x)
    ds.SliceThickness = _ds(spacing[2])
    ds.SpacingBetweenSlices = _ds(spacing[2])
    ds.SamplesPerPixel = 1
    ds.PhotometricInterpretation = "MONOCHROME2"
    ds.Rows, ds.Columns = int(shape_zyx[1]), int(shape_zyx[2])
    ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 1
    ds.RescaleIntercept, ds.RescaleSlope, ds.RescaleType = "0", "1", "HU"
    ds.WindowCenter, ds.WindowWidth = "400", "2000"  # a bone window: sinus CT is read in one
    ds.WindowCenterWidthExplanation = "BONE"
    if anonymize:
        ds.PatientIdentityRemoved = "YES"
        ds.DeidentificationMethod = "vict: PS3.15 Basic Application Confidentiality Profile"
        code = Dataset()
        code.CodeValue, code.CodingSchemeDesignator = "113100", "DCM"
        code.CodeMeaning = "Basic Application Confidentiality Profile"
        ds.DeidentificationMethodCodeSequence = Sequence([code])
        ds.BurnedInAnnotation = "NO"
    return ds


def _reference_source_series(ds: Any, src_meta: dict[str, Any], source_sops: list[str], one_to_one: bool,
                             description: str) -> bool:
    """Add DerivationDescription and ReferencedSeriesSequence to ``ds`` when the source is a DICOM series
    (listing its instances unless each slice references its own); True when it is."""
    from pydicom.dataset import Dataset
    from pydicom.sequence import Sequence

    if not src_meta.get("SeriesInstanceUID"):
        return False

    def instance_ref(sop: str) -> Dataset:
        item = Dataset()
        item.ReferencedSOPClassUID = src_meta.get("SOPClassUID", _CT_IMAGE_STORAGE)
        item.ReferencedSOPInstanceUID = sop
        return item

    ds.DerivationDescription = (f"{description}: derived by vict from series "
                                f"{src_meta.get('SeriesInstanceUID', 'unknown')}")
    series_ref = Dataset()
    series_ref.SeriesInstanceUID = src_meta.get("SeriesInstanceUID", "")
    # Each slice references the source slice it derives from; listing every source
    # instance in every file made writing 300 slices 10x slower (90,000 items).
    if not one_to_one:
        series_ref.ReferencedInstanceSequence = Sequence([instance_ref(sop) for sop in source_sops])
    ds.ReferencedSeriesSequence = Sequence([series_ref])
    return True


def _file_meta() -> Any:
    """The file meta information every slice shares (all but MediaStorageSOPInstanceUID)."""
    from pydicom.dataset import FileMetaDataset
    from pydicom.uid import PYDICOM_IMPLEMENTATION_UID, ExplicitVRLittleEndian

    file_meta = FileMetaDataset()
    file_meta.FileMetaInformationVersion = b"\x00\x01"
    file_meta.MediaStorageSOPClassUID = _CT_IMAGE_STORAGE
    file_meta.TransferSyntaxUID = ExplicitVRLittleEndian
    file_meta.ImplementationClassUID = PYDICOM_IMPLEMENTATION_UID
    file_meta.ImplementationVersionName = "VICT"
    return file_meta


def _slice_elements(k: int, sop_uid: str, position: np.ndarray, normal: np.ndarray,
                    source_ref: tuple[str, str, str | None] | None) -> list[tuple[int, bytes]]:
    """``(tag, bytes)`` of the elements of slice ``k`` alone: SOP instance, number, position, location and,
    given ``(source SOP class, source slice's SOP instance, source series UID or None)``, its references."""
    own = [(0x00080018, _element(0x00080018, "UI", sop_uid)),
           (0x00200013, _element(0x00200013, "IS", str(k + 1))),
           (0x00200032, _element(0x00200032, "DS", "\\".join(_ds(v) for v in position))),
           (0x00201041, _element(0x00201041, "DS", _ds(position @ normal)))]
    if source_ref is not None:
        ref_class, ref_sop, ref_series = source_ref
        ref = _instance_ref_item(ref_class, ref_sop)
        own.append((0x00082112, _sequence(0x00082112, [ref])))
        if ref_series is not None:
            own.append((0x00081115, _sequence(0x00081115, [
                _sequence(0x0008114A, [ref]) + _element(0x0020000E, "UI", ref_series)])))
    return own


def _write_slices(folder: Path, values: np.ndarray, shared: list[tuple[int, bytes]],
                  shared_meta: list[tuple[int, bytes]], *, origin: np.ndarray, direction: np.ndarray,
                  spacing: list[float], source_refs: tuple[str, list[str], str | None] | None) -> None:
    """One file per slice, ``IM00001.dcm``, ...: preamble, file meta, the elements in tag order, pixels.

    ``source_refs``: ``(source SOP class, the source slices' SOP instances, source series UID or None)``
    when each slice references its own source slice.
    """
    from pydicom.uid import generate_uid

    pixel_header = _pixel_data_header(values[0].nbytes)
    slice_dir = direction[:, 2] * spacing[2]
    normal = np.cross(direction[:, 0], direction[:, 1])
    for k in range(values.shape[0]):
        sop_uid = generate_uid()
        source_ref = None
        if source_refs is not None:
            source_ref = (source_refs[0], source_refs[1][k], source_refs[2])
        own = _slice_elements(k, sop_uid, origin + k * slice_dir, normal, source_ref)
        meta = b"".join(e for _, e in sorted([*shared_meta, (0x00020003, _element(0x00020003, "UI", sop_uid))]))
        with open(folder / f"IM{k + 1:05d}.dcm", "wb") as fh:
            fh.write(b"".join([_PREAMBLE, struct.pack("<HH2sHI", 0x0002, 0x0000, b"UL", 4, len(meta)), meta,
                               *(e for _, e in sorted(shared + own)), pixel_header]))
            fh.write(np.ascontiguousarray(values[k]).data)


_PREAMBLE = b"\x00" * 128 + b"DICM"


def _encoded_elements(ds: Any, charset: Any) -> list[tuple[int, bytes]]:
    """``(tag, bytes)`` of each element of ``ds``, Explicit VR Little Endian, strings in ``charset``
    (what :func:`pydicom.filewriter.write_dataset` writes for each, ambiguous VRs resolved alike)."""
    from pydicom.filebase import DicomBytesIO
    from pydicom.filewriter import correct_ambiguous_vr, write_data_element

    out = []
    for elem in correct_ambiguous_vr(ds, True):
        fp = DicomBytesIO()
        fp.is_little_endian, fp.is_implicit_VR = True, False
        write_data_element(fp, elem, charset)
        out.append((int(elem.tag), fp.getvalue()))
    return out


def _element(tag: int, vr: str, text: str) -> bytes:
    """An ASCII short-VR element (UI, IS, DS), Explicit VR Little Endian, padded to even length as
    PS3.5 §6.2 asks (UI with NUL, the others with a space)."""
    value = text.encode("ascii")
    if len(value) % 2:
        value += b"\x00" if vr == "UI" else b" "
    return struct.pack("<HH2sH", tag >> 16, tag & 0xFFFF, vr.encode("ascii"), len(value)) + value


def _sequence(tag: int, items: list[bytes]) -> bytes:
    """A sequence of defined length holding the encoded ``items`` (each an item's elements)."""
    body = b"".join(struct.pack("<HHI", 0xFFFE, 0xE000, len(item)) + item for item in items)
    return struct.pack("<HH2sHI", tag >> 16, tag & 0xFFFF, b"SQ", 0, len(body)) + body


def _instance_ref_item(sop_class: str, sop_instance: str) -> bytes:
    """Elements of a referenced-instance item: ReferencedSOPClassUID, ReferencedSOPInstanceUID."""
    return _element(0x00081150, "UI", sop_class) + _element(0x00081155, "UI", sop_instance)


def _pixel_data_header(n_bytes: int) -> bytes:
    """Tag, VR (OW: 16-bit words), reserved bytes and length of a native (uncompressed) PixelData."""
    if n_bytes % 2 or n_bytes >= 0xFFFFFFFF:
        raise ValueError(f"write_ct_dicom: {n_bytes} bytes of pixel data cannot be one native PixelData value")
    return struct.pack("<HH2sHI", 0x7FE0, 0x0010, b"OW", 0, n_bytes)
