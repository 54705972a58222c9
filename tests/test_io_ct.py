"""CT I/O: DICOM series round trips, derived series, series checks and resampling, NRRD."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pydicom
import pytest
import SimpleITK as sitk
from scipy.spatial.transform import Rotation

from vict.errors import VictError
from vict.io import CT, describe, read_ct, write_ct_dicom, write_ct_nrrd

SHAPE = (20, 24, 32)  # z, y, x
GRAD = np.array([12.0, -8.0, 25.0])  # HU per mm along L, P, S: an analytic, linear field


def _analytic(points_lps: np.ndarray) -> np.ndarray:
    return points_lps @ GRAD + 100.0


def _grid_points(ct: CT) -> np.ndarray:
    """LPS points of every voxel, shaped [z, y, x, 3]."""
    z, y, x = np.meshgrid(*(np.arange(n) for n in ct.hu.shape), indexing="ij")
    idx = np.stack([x, y, z], axis=-1).astype(float)
    return idx @ (np.asarray(ct.direction) @ np.diag(ct.spacing)).T + np.asarray(ct.origin)


def _oblique_ct(values: np.ndarray | None = None) -> CT:
    direction = Rotation.from_euler("xyz", [10, -20, 30], degrees=True).as_matrix()
    hu = values if values is not None else np.random.default_rng(0).integers(
        -1024, 3000, SHAPE).astype(np.int16)
    return CT(hu=hu, spacing=(0.7, 0.8, 1.25), origin=(-10.5, 20.25, -30.0), direction=direction)


def _ramp_ct(spacing_z: float = 1.25) -> CT:
    ct = CT(hu=np.zeros(SHAPE, np.int16), spacing=(0.7, 0.8, spacing_z), origin=(-11.0, 7.5, -40.0))
    ct.hu = np.rint(_analytic(_grid_points(ct))).astype(np.int16)
    return ct


def _slices(folder: Path) -> list[Path]:
    return sorted(folder.glob("*.dcm"))


def _rewrite(folder: Path, edit) -> None:
    """Apply ``edit(k, dataset)`` to every slice file (in InstanceNumber order) and save it."""
    for k, f in enumerate(_slices(folder)):
        ds = pydicom.dcmread(f)
        edit(k, ds)
        ds.save_as(f)


def test_dicom_round_trip_exact_read_ct_sitk_pydicom(tmp_path):
    ct = _oblique_ct()
    out = write_ct_dicom(ct, tmp_path / "s", identity={"PatientName": "VICT^SYNTHETIC^s01", "PatientID": "s01"})
    back = read_ct(out)
    assert back.hu.dtype == np.int16 and np.array_equal(back.hu, ct.hu)
    np.testing.assert_allclose(back.spacing, ct.spacing, atol=1e-9)
    np.testing.assert_allclose(back.origin, ct.origin, atol=1e-9)
    np.testing.assert_allclose(back.direction, ct.direction, atol=1e-12)
    assert back.meta["PatientName"] == "VICT^SYNTHETIC^s01" and back.meta["PatientID"] == "s01"

    reader = sitk.ImageSeriesReader()
    reader.SetFileNames(reader.GetGDCMSeriesFileNames(str(out)))
    img = reader.Execute()
    assert np.array_equal(sitk.GetArrayFromImage(img), ct.hu)
    np.testing.assert_allclose(img.GetSpacing(), ct.spacing, atol=1e-9)
    np.testing.assert_allclose(img.GetOrigin(), ct.origin, atol=1e-9)
    np.testing.assert_allclose(np.reshape(img.GetDirection(), (3, 3)), ct.direction, atol=1e-12)

    files = _slices(out)
    ds = pydicom.dcmread(files[7])
    assert np.array_equal(ds.pixel_array * float(ds.RescaleSlope) + float(ds.RescaleIntercept), ct.hu[7])
    expected_ipp = np.asarray(ct.origin) + 7 * ct.direction[:, 2] * ct.spacing[2]
    np.testing.assert_allclose([float(v) for v in ds.ImagePositionPatient], expected_ipp, atol=1e-9)
    assert [float(v) for v in ds.PixelSpacing] == [0.8, 0.7]  # row spacing (y), column spacing (x)


def test_float_input_is_rounded(tmp_path):
    ct = _oblique_ct(np.full(SHAPE, 10.4, np.float32))
    ct.hu[0, 0, 0] = -999.6
    back = read_ct(write_ct_dicom(ct, tmp_path / "s"))
    assert back.hu[0, 0, 0] == -1000 and back.hu[1, 1, 1] == 10


def test_derived_series_keeps_identity_and_references_source(tmp_path):
    src = read_ct(write_ct_dicom(_oblique_ct(), tmp_path / "pct",
                                 identity={"PatientName": "VICT^SYNTHETIC^s02", "PatientID": "s02"}))
    derived = src.with_values(np.where(src.hu > 500, src.hu, -1000).astype(np.int16))
    out = write_ct_dicom(derived, tmp_path / "vict", source=src, description="viCT maxillary")
    back = read_ct(out)
    assert np.array_equal(back.hu, derived.hu)
    for kw in ("PatientName", "PatientID", "StudyInstanceUID", "FrameOfReferenceUID"):
        assert back.meta[kw] == src.meta[kw]
    assert back.meta["SeriesInstanceUID"] != src.meta["SeriesInstanceUID"]
    assert not set(back.meta["SOPInstanceUIDs"]) & set(src.meta["SOPInstanceUIDs"])
    ds = pydicom.dcmread(_slices(out)[3])
    assert list(ds.ImageType) == ["DERIVED", "SECONDARY", "AXIAL"]
    assert ds.SeriesDescription == "viCT maxillary"
    assert ds.ReferencedSeriesSequence[0].SeriesInstanceUID == src.meta["SeriesInstanceUID"]
    assert ds.SourceImageSequence[0].ReferencedSOPInstanceUID == src.meta["SOPInstanceUIDs"][3]
    assert src.meta["SeriesInstanceUID"] in ds.DerivationDescription


def _fresh(ds):
    """A new dataset holding ``ds``'s values (sequences too), so that writing it encodes every element."""
    from pydicom.dataelem import DataElement
    from pydicom.dataset import Dataset
    from pydicom.sequence import Sequence

    out = Dataset()
    for elem in ds:
        value = Sequence([_fresh(item) for item in elem.value]) if elem.VR == "SQ" else elem.value
        out.add(DataElement(elem.tag, elem.VR, value))
    return out


@pytest.mark.parametrize("kind", ["original", "derived", "derived_resampled_source", "anonymized"])
def test_slices_are_what_pydicom_writes_byte_for_byte(tmp_path, kind):
    # write_ct_dicom encodes the elements a slice shares once and the few it does not by hand; each file
    # must be what pydicom.dcmwrite writes for the same values.
    from pydicom.dataset import FileMetaDataset
    from pydicom.filebase import DicomBytesIO

    pct = _oblique_ct()
    ident = {"PatientName": "Müller^Jörg", "PatientID": "s03"}  # non-ASCII: the UTF-8 character set
    if kind == "original":
        out = write_ct_dicom(pct, tmp_path / "s", identity=ident)
    else:
        src = read_ct(write_ct_dicom(pct, tmp_path / "pct", identity=ident))
        if kind == "derived_resampled_source":  # not one slice per source slice: the series lists them all
            src.meta["resampled"] = True
        out = write_ct_dicom(src.with_values(src.hu // 2), tmp_path / "s", source=src,
                             anonymize=kind == "anonymized")
    files = _slices(out)
    assert len(files) == SHAPE[0]
    for f in (files[0], files[7], files[-1]):
        ds = pydicom.dcmread(f)
        fresh = _fresh(ds)
        fresh.file_meta = FileMetaDataset(_fresh(ds.file_meta))
        buf = DicomBytesIO()
        pydicom.dcmwrite(buf, fresh, enforce_file_format=True)
        assert buf.getvalue() == f.read_bytes(), f.name
    if kind == "derived":
        assert ds.SourceImageSequence[0].ReferencedSOPInstanceUID == src.meta["SOPInstanceUIDs"][-1]
        refs = ds.ReferencedSeriesSequence[0].ReferencedInstanceSequence
        assert [r.ReferencedSOPInstanceUID for r in refs] == [src.meta["SOPInstanceUIDs"][-1]]
    if kind == "derived_resampled_source":
        assert "SourceImageSequence" not in ds
        assert len(ds.ReferencedSeriesSequence[0].ReferencedInstanceSequence) == SHAPE[0]
    assert np.array_equal(read_ct(out).hu, pct.hu if kind == "original" else pct.hu // 2)


@pytest.mark.skipif(not Path("/usr/bin/dciodvfy").exists(), reason="dciodvfy (dicom3tools) not installed")
def test_dciodvfy_reports_no_errors(tmp_path):
    src = read_ct(write_ct_dicom(_oblique_ct(), tmp_path / "pct"))
    out = write_ct_dicom(src, tmp_path / "vict", source=src, description="viCT")
    for folder in (tmp_path / "pct", out):
        result = subprocess.run(["/usr/bin/dciodvfy", str(_slices(folder)[2])], capture_output=True, text=True)
        report = result.stdout + result.stderr
        assert "CTImage" in report
        assert not [line for line in report.splitlines() if line.startswith("Error")], report


def test_mixed_series_refused_with_listing_then_selectable(tmp_path):
    a = write_ct_dicom(_oblique_ct(), tmp_path / "mixed" / "a", description="bone")
    write_ct_dicom(_ramp_ct(), tmp_path / "mixed" / "b", description="soft")
    uid_a = pydicom.dcmread(_slices(a)[0]).SeriesInstanceUID
    with pytest.raises(VictError) as err:
        read_ct(tmp_path / "mixed")
    msg = str(err.value)
    assert "2 DICOM series" in msg and uid_a in msg and "bone" in msg and "20 slices" in msg
    assert "series_uid" in msg
    assert np.array_equal(read_ct(tmp_path / "mixed", series_uid=uid_a).hu, _oblique_ct().hu)


def test_missing_slice_refused(tmp_path):
    out = write_ct_dicom(_ramp_ct(), tmp_path / "s")
    files = _slices(out)
    files[9].unlink()
    with pytest.raises(VictError, match=rf"missing between {files[8].name} .*and {files[10].name}"):
        read_ct(out)


def test_no_dicom_and_non_ct_refused(tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "notes.txt").write_text("not dicom")
    with pytest.raises(VictError, match="no DICOM image files"):
        read_ct(tmp_path / "empty")
    out = write_ct_dicom(_ramp_ct(), tmp_path / "mr")
    _rewrite(out, lambda k, ds: setattr(ds, "Modality", "MR"))
    with pytest.raises(VictError, match="Modality 'MR'"):
        read_ct(out)


def test_corrupted_pixel_data_refused(tmp_path):
    out = write_ct_dicom(_ramp_ct(), tmp_path / "s")
    victim = _slices(out)[5]
    victim.write_bytes(victim.read_bytes()[:-700])
    with pytest.raises(VictError, match=victim.name):
        read_ct(out)


def test_uneven_spacing_resampled_against_analytic(tmp_path):
    ct = _ramp_ct()
    out = write_ct_dicom(ct, tmp_path / "s")
    rng = np.random.default_rng(3)
    jitter = np.concatenate([[0.0], rng.uniform(-0.25, 0.25, SHAPE[0] - 2), [0.0]])
    s = np.asarray(ct.origin)

    def perturb(k, ds):
        z = s[2] + k * 1.25 + jitter[k]
        ds.ImagePositionPatient = [s[0], s[1], z]
        rows, cols = np.meshgrid(np.arange(SHAPE[1]), np.arange(SHAPE[2]), indexing="ij")
        pts = np.stack([s[0] + cols * 0.7, s[1] + rows * 0.8, np.full(rows.shape, z)], axis=-1)
        ds.PixelData = np.rint(_analytic(pts)).astype("<i2").tobytes()

    _rewrite(out, perturb)
    back = read_ct(out)
    assert back.meta["resampled"] is True and back.hu.dtype == np.float32
    assert back.spacing[2] == pytest.approx(np.median(np.diff(np.arange(SHAPE[0]) * 1.25 + jitter)))
    assert back.hu.shape[0] == int(np.floor(1.25 * (SHAPE[0] - 1) / back.spacing[2] + 1e-6)) + 1
    err = np.abs(back.hu - _analytic(_grid_points(back)))
    assert err.max() <= 0.51  # only the integer rounding of the written slices


def test_wildly_uneven_spacing_refused(tmp_path):
    out = write_ct_dicom(_ramp_ct(), tmp_path / "s")
    z = np.concatenate([np.arange(10) * 1.25, 11.25 + 3.3 + np.arange(10) * 1.25])
    _rewrite(out, lambda k, ds: setattr(ds, "ImagePositionPatient", [-11.0, 7.5, -40.0 + z[k]]))
    with pytest.raises(VictError, match="vary too much"):
        read_ct(out)


def test_gantry_tilt_resampled_against_analytic(tmp_path):
    out = write_ct_dicom(_ramp_ct(), tmp_path / "s")
    tilt = np.deg2rad(15.0)
    step = np.array([0.0, 1.25 * np.tan(tilt), 1.25])  # each slice shifted posteriorly: a sheared grid
    p0 = np.array([-11.0, 7.5, -40.0])

    def shear(k, ds):
        pos = p0 + k * step
        ds.ImagePositionPatient = [float(v) for v in pos]
        rows, cols = np.meshgrid(np.arange(SHAPE[1]), np.arange(SHAPE[2]), indexing="ij")
        pts = np.stack([pos[0] + cols * 0.7, pos[1] + rows * 0.8, np.full(rows.shape, pos[2])], axis=-1)
        ds.PixelData = np.rint(_analytic(pts)).astype("<i2").tobytes()

    _rewrite(out, shear)
    back = read_ct(out)
    assert back.meta["resampled"] is True
    np.testing.assert_allclose(back.spacing, (0.7, 0.8, 1.25), atol=1e-9)
    np.testing.assert_allclose(back.direction, np.eye(3), atol=1e-12)
    # The footprint is the middle slice's: shifted by half the total shear.
    np.testing.assert_allclose(back.origin, p0 + [0.0, 10 * step[1], 0.0], atol=1e-9)
    err = np.abs(back.hu - _analytic(_grid_points(back)))
    rows_inside = slice(5, SHAPE[1] - 5)  # the shear moves the end planes by 4.2 rows
    assert err[:, rows_inside, :].max() <= 0.51
    assert back.hu[0, -1, 0] == -1000.0  # outside the first plane's footprint: air


def test_missing_rescale_plausible_hu_read_else_refused(tmp_path):
    ct = _ramp_ct()
    ct.hu[0, 0, :] = -1000
    out = write_ct_dicom(ct, tmp_path / "s")

    def drop(k, ds):
        del ds.RescaleSlope, ds.RescaleIntercept, ds.RescaleType

    _rewrite(out, drop)
    assert np.array_equal(read_ct(out).hu, ct.hu)
    raw = write_ct_dicom(CT(hu=np.full(SHAPE, 1024, np.int16), spacing=(1, 1, 1), origin=(0, 0, 0)),
                         tmp_path / "raw")
    _rewrite(raw, drop)
    with pytest.raises(VictError, match="do not look like HU"):
        read_ct(raw)


def test_nrrd_and_nifti_round_trip(tmp_path):
    ct = _oblique_ct()
    for name in ("ct.nrrd", "ct.nii.gz"):
        back = read_ct(write_ct_nrrd(ct, tmp_path / name))
        assert back.hu.dtype == np.int16 and np.array_equal(back.hu, ct.hu)
        np.testing.assert_allclose(back.spacing, ct.spacing, atol=1e-6)
        np.testing.assert_allclose(back.origin, ct.origin, atol=1e-5)
        np.testing.assert_allclose(back.direction, ct.direction, atol=1e-6)
        assert back.meta == {}
    mask = write_ct_nrrd(ct.hu > 0, tmp_path / "mask.nrrd", like=ct)
    assert np.array_equal(sitk.GetArrayFromImage(sitk.ReadImage(str(mask))), (ct.hu > 0).astype(np.uint8))


def test_nrrd_without_orientation_gets_identity(tmp_path, caplog):
    header = ("NRRD0004\ntype: short\ndimension: 3\nsizes: 4 3 2\nspacings: 1.5 1.5 2\nencoding: raw\n"
              "endian: little\n\n")
    path = tmp_path / "plain.nrrd"
    path.write_bytes(header.encode() + np.arange(24, dtype="<i2").tobytes())
    ct = read_ct(path)
    assert np.array_equal(ct.direction, np.eye(3))
    assert ct.hu.shape == (2, 3, 4) and ct.hu[1, 2, 3] == 23
    assert "no orientation" in caplog.text


def test_unknown_path_refused(tmp_path):
    (tmp_path / "x.txt").write_text("x")
    with pytest.raises(VictError, match="not a CT"):
        read_ct(tmp_path / "x.txt")


def test_describe_dicom_lists_series_and_geometry(tmp_path):
    out = write_ct_dicom(_ramp_ct(), tmp_path / "s", identity={"PatientID": "s07"}, description="pct")
    text = describe(out)
    assert "32 x 24 x 20 voxels" in text and "patient s07" in text and "20 slices" in text
    assert "(0.7, 0.8, 1.25) mm" in text
    hu = _ramp_ct().hu
    assert f"HU min / max: {hu.min():g} / {hu.max():g}" in text


def test_atomic_write_replaces_folder(tmp_path):
    out = write_ct_dicom(_ramp_ct(), tmp_path / "s")
    shutil.copy(_slices(out)[0], out / "stale.dcm")
    write_ct_dicom(_ramp_ct(), out)
    assert len(_slices(out)) == SHAPE[0] and not (out / "stale.dcm").exists()


def test_atomic_outputs_get_the_usual_permissions(tmp_path):
    """Outputs are readable by the group and others as the umask allows, like open() and mkdir(),
    not private as mkstemp / mkdtemp make them (results folders are shared on clusters)."""
    import os
    import stat

    from vict.fsutil import atomic_dir, atomic_file

    old = os.umask(0o022)
    try:
        with atomic_file(tmp_path / "a.json") as tmp:
            tmp.write_text("{}")
        with atomic_dir(tmp_path / "d") as tmp:
            (tmp / "x.txt").write_text("x")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.json").stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "d").stat().st_mode) == 0o755


def test_anonymized_series_drops_identity_and_keeps_the_image(tmp_path):
    ident = {"PatientName": "DOE^JANE", "PatientID": "MRN123", "PatientBirthDate": "19600101", "PatientSex": "F",
             "PatientAge": "064Y", "InstitutionName": "St Elsewhere", "AccessionNumber": "A77",
             "ReferringPhysicianName": "HOUSE^G", "StudyDate": "20250101"}
    src = read_ct(write_ct_dicom(_oblique_ct(), tmp_path / "pct", identity=ident))
    out = write_ct_dicom(src, tmp_path / "anon", source=src, description="viCT", anonymize=True)
    again = write_ct_dicom(src, tmp_path / "anon2", source=src, description="viCT", anonymize=True)
    back = read_ct(out)
    assert np.array_equal(back.hu, src.hu) and np.allclose(back.origin, src.origin)
    assert np.allclose(back.direction, src.direction)
    ds = pydicom.dcmread(_slices(out)[0])
    text = "\n".join(str(el.value) for el in ds.iterall() if el.keyword != "PixelData")
    for secret in ("DOE", "MRN123", "19600101", "St Elsewhere", "A77", "HOUSE", "20250101",
                   src.meta["StudyInstanceUID"], src.meta["FrameOfReferenceUID"], src.meta["SeriesInstanceUID"],
                   *src.meta["SOPInstanceUIDs"]):
        assert secret not in text, secret
    assert "PatientAge" not in ds and "InstitutionName" not in ds and "SourceImageSequence" not in ds
    assert ds.PatientIdentityRemoved == "YES" and ds.DeidentificationMethodCodeSequence[0].CodeValue == "113100"
    # a pseudonym and UIDs that are the same for every series written from this patient and study
    ds2 = pydicom.dcmread(_slices(again)[0])
    assert ds.PatientID == ds2.PatientID and ds.PatientID.startswith("VICT-")
    assert ds.StudyInstanceUID == ds2.StudyInstanceUID and ds.FrameOfReferenceUID == ds2.FrameOfReferenceUID
    if Path("/usr/bin/dciodvfy").exists():
        res = subprocess.run(["/usr/bin/dciodvfy", str(_slices(out)[1])], capture_output=True, text=True)
        assert not [line for line in (res.stdout + res.stderr).splitlines() if line.startswith("Error")], res.stderr
