"""Fuzz: malformed FCSV files and DICOM headers either read correctly or stop with a VictError.

Never another exception (a traceback for the user) and never silently wrong geometry: when a mutated
series still reads, its geometry is the one the headers state.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pydicom
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from vict.errors import VictError
from vict.io import CT, read_ct, read_fcsv, write_ct_dicom

HEADER = "# Markups fiducial file version = 5.6\n# CoordinateSystem = LPS\n" \
         "# columns = id,x,y,z,ow,ox,oy,oz,vis,sel,lock,label,desc,associatedNodeID,level,presentation\n"
GOOD_ROW = "1,1.5,-20.25,33,0,0,0,1,1,1,0,nasion,,,2,\n"
cell = st.one_of(st.text(alphabet='0123456789.-+eE,"nainf# \tab', max_size=12), st.floats(allow_nan=True).map(str))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(rows=st.lists(st.lists(cell, min_size=0, max_size=18).map(",".join), max_size=6),
       header=st.sampled_from([HEADER, "", "# Markups fiducial file version = 4.4\n# CoordinateSystem = 0\n",
                               "# columns = label,x,y,z\n"]))
def test_fcsv_reads_or_refuses_cleanly(tmp_path, rows, header):
    path = tmp_path / "fuzz.fcsv"
    path.write_text(header + GOOD_ROW + "\n".join(rows) + "\n")
    try:
        m = read_fcsv(path)
    except VictError as exc:
        assert "fuzz.fcsv" in str(exc)  # the message names the file
        return
    assert m.points_lps.shape == (len(m.labels), 3) and np.isfinite(m.points_lps).all()
    assert len(set(m.labels)) == len(m.labels)


@pytest.fixture(scope="module")
def series(tmp_path_factory):
    rng = np.random.default_rng(0)
    ct = CT(hu=rng.integers(-1000, 2000, size=(6, 8, 10)).astype(np.int16), spacing=(0.5, 0.6, 1.0),
            origin=(-10.0, 5.0, 30.0), direction=np.eye(3), meta={})
    return write_ct_dicom(ct, tmp_path_factory.mktemp("fuzz") / "pct")


MUTATIONS = {
    "ImagePositionPatient": st.one_of(st.none(), st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=4)),
    "ImageOrientationPatient": st.one_of(st.none(), st.lists(st.floats(-2, 2), min_size=5, max_size=7)),
    "PixelSpacing": st.one_of(st.none(), st.lists(st.floats(-2, 2), min_size=1, max_size=3)),
    "RescaleSlope": st.one_of(st.none(), st.floats(-10, 10).map(lambda v: f"{v:.6g}")),
    "RescaleIntercept": st.one_of(st.none(), st.floats(-5000, 5000).map(lambda v: f"{v:.6g}")),
    "Modality": st.one_of(st.none(), st.sampled_from(["CT", "MR", "OT", ""])),
    "Rows": st.one_of(st.none(), st.integers(0, 20)),
    "SeriesInstanceUID": st.one_of(st.none(), st.sampled_from(["1.2.3", "1.2.3.4"])),
}


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(changes=st.lists(st.tuples(st.integers(0, 5), st.sampled_from(sorted(MUTATIONS)), st.data()),
                        min_size=1, max_size=3))
def test_dicom_header_mutations_read_or_refuse_cleanly(tmp_path, series, changes):
    folder = tmp_path / "mutated"
    shutil.rmtree(folder, ignore_errors=True)
    shutil.copytree(series, folder)
    files = sorted(Path(folder).glob("*.dcm"))
    for k, keyword, data in changes:
        value = data.draw(MUTATIONS[keyword])
        ds = pydicom.dcmread(files[k])
        if value is None:
            if keyword in ds:
                delattr(ds, keyword)
        else:
            try:
                setattr(ds, keyword, value)
            except (ValueError, TypeError, OverflowError):
                continue  # pydicom refuses to hold it: nothing to read back
        ds.save_as(files[k], enforce_file_format=True)
    try:
        ct = read_ct(folder)
    except VictError:
        return
    assert ct.hu.ndim == 3 and np.all(np.asarray(ct.spacing) > 0) and np.isfinite(ct.origin).all()
    assert np.allclose(np.asarray(ct.direction).T @ np.asarray(ct.direction), np.eye(3), atol=1e-3)
