"""kneepipe.io.dicom: geometry tags are read, patient-identifying tags never leave the file."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kneepipe.errors import InputError

pydicom = pytest.importorskip("pydicom")

from kneepipe.io.dicom import read_eos_dicom  # noqa: E402

SECRET_NAME = "Zyxwvut^Qponmlk"
SECRET_ID = "PID-98765-SECRET"
SECRET_BIRTH = "19420317"


def _write_dicom(path: Path, *, pixel_spacing=(0.179, 0.179), with_distances=True) -> Path:
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import ExplicitVRLittleEndian, generate_uid

    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.1.1"  # digital X-ray
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = Dataset()
    ds.file_meta = meta
    ds.PatientName = SECRET_NAME
    ds.PatientID = SECRET_ID
    ds.PatientBirthDate = SECRET_BIRTH
    ds.InstitutionName = "Secret Hospital"
    ds.SOPClassUID = meta.MediaStorageSOPClassUID
    ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
    ds.Modality = "DX"
    if pixel_spacing is not None:
        ds.PixelSpacing = list(pixel_spacing)
    ds.ImagerPixelSpacing = [0.254, 0.254]
    if with_distances:
        ds.DistanceSourceToDetector = 1300.0
        ds.DistanceSourceToIsocenter = 987.0
    img = np.zeros((8, 6), np.uint16)
    img[2:5, 1:4] = 1000
    ds.Rows, ds.Columns = img.shape
    ds.SamplesPerPixel = 1
    ds.PhotometricInterpretation = "MONOCHROME2"
    ds.BitsAllocated = 16
    ds.BitsStored = 16
    ds.HighBit = 15
    ds.PixelRepresentation = 0
    ds.PixelData = img.tobytes()
    ds.save_as(str(path), enforce_file_format=True)
    return path


def test_reads_geometry_and_image(tmp_path: Path) -> None:
    info, image = read_eos_dicom(_write_dicom(tmp_path / "frontal.dcm"), with_image=True)
    assert info.pixel_spacing_mm == (0.179, 0.179)
    assert info.imager_pixel_spacing_mm == (0.254, 0.254)
    assert info.source_isocentre_mm == 987.0 and info.source_detector_mm == 1300.0
    assert (info.rows, info.columns) == (8, 6)
    assert info.isocentre_pixel_mm() == 0.179
    assert image.shape == (8, 6) and image[3, 2] == 1000


def test_isocentre_pixel_from_imager_spacing(tmp_path: Path) -> None:
    info, image = read_eos_dicom(_write_dicom(tmp_path / "f.dcm", pixel_spacing=None))
    assert image is None
    assert info.isocentre_pixel_mm() == pytest.approx(0.254 * 987.0 / 1300.0)
    info, _ = read_eos_dicom(_write_dicom(tmp_path / "g.dcm", pixel_spacing=None,
                                          with_distances=False))
    assert info.isocentre_pixel_mm() is None


def test_no_patient_data_in_outputs_or_logs(tmp_path: Path, caplog: pytest.LogCaptureFixture
                                            ) -> None:
    path = _write_dicom(tmp_path / "frontal.dcm")
    assert SECRET_NAME.encode() in path.read_bytes()  # the file does hold it
    caplog.set_level(logging.DEBUG)
    info, _ = read_eos_dicom(path, with_image=True)
    out = tmp_path / "out.json"
    out.write_text(json.dumps(info.to_dict()))
    texts = [out.read_text(), repr(info), caplog.text]
    # a broken copy of the same file: the error message must not leak either
    broken = tmp_path / "broken.dcm"
    broken.write_bytes(path.read_bytes()[:-20].replace(b"DX", b"\xff\xfe"))
    bad = tmp_path / "bad.dcm"
    bad.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 3])
    for p in (broken, bad):
        try:
            read_eos_dicom(p, with_image=True)
        except InputError as exc:
            texts.append(str(exc))
    texts.append(caplog.text)
    for text in texts:
        for secret in (SECRET_NAME, "Zyxwvut", SECRET_ID, SECRET_BIRTH, "Secret Hospital"):
            assert secret not in text
    assert set(info.to_dict()) == {"source", "rows", "columns", "pixel_spacing_mm",
                                   "imager_pixel_spacing_mm", "source_isocentre_mm",
                                   "source_detector_mm", "isocentre_pixel_mm"}


def test_not_dicom(tmp_path: Path) -> None:
    (tmp_path / "x.dcm").write_bytes(b"hello")
    with pytest.raises(InputError, match="cannot read as DICOM"):
        read_eos_dicom(tmp_path / "x.dcm")


@settings(max_examples=50, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(body=st.binary(max_size=400), preamble=st.booleans())
def test_garbage_raises_input_error(tmp_path: Path, body: bytes, preamble: bool) -> None:
    path = tmp_path / "g.dcm"
    path.write_bytes((b"\x00" * 128 + b"DICM" if preamble else b"") + body)
    try:
        read_eos_dicom(path, with_image=True)
    except InputError:
        pass


def test_a_dicom_marker_with_junk_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "frontal.dcm"
    path.write_bytes(b"\0" * 128 + b"DICM" + b"junk" * 50)
    with pytest.raises(InputError) as info:
        read_eos_dicom(path)
    assert info.value.path == path
    assert "not an image" in info.value.problem or "cannot read as DICOM" in info.value.problem
