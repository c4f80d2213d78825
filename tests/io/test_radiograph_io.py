"""Radiographs as images in detector mm (kneepipe.io.radiograph), and behind the QC overlay."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from kneepipe.errors import InputError
from kneepipe.io.radiograph import read_radiograph
from kneepipe.paths import SubjectInputs


def _tiff(path: Path, image: np.ndarray, sidecar: dict | None) -> Path:
    import tifffile

    path.parent.mkdir(parents=True, exist_ok=True)
    tifffile.imwrite(path, image)
    if sidecar is not None:
        path.with_name(f"{path.stem}_image.json").write_text(json.dumps(sidecar))
    return path


def test_a_dicom_round_trip_gives_the_values_and_the_grid(tmp_path: Path) -> None:
    pytest.importorskip("pydicom")
    from kneepipe.io.dicom import read_eos_dicom, write_eos_dicom

    stored = np.arange(12 * 7, dtype=np.uint16).reshape(12, 7) * 100
    path = write_eos_dicom(tmp_path / "frontal.dcm", stored, pixel_mm=0.179,
                           source_isocentre_mm=987.0, source_detector_mm=1300.0,
                           rescale_slope=1e-4, rescale_intercept=-0.5)
    (tmp_path / "frontal_image.json").write_text(json.dumps({"c0": 3.0, "r0": 10.0}))
    info, back = read_eos_dicom(path, with_image=True)
    assert np.array_equal(back, stored) and info.source_isocentre_mm == 987.0
    assert info.imager_pixel_spacing_mm[0] == pytest.approx(0.179 * 1300.0 / 987.0)
    r = read_radiograph(path)
    np.testing.assert_allclose(r.image, stored * 1e-4 - 0.5)
    assert (r.pixel_mm, r.c0, r.r0, r.notes) == (0.179, 3.0, 10.0, ())
    # pixel edges: column 0 starts half a pixel left of its centre at u = -3 px
    assert r.extent_mm == pytest.approx((-3.5 * 0.179, 3.5 * 0.179, -1.5 * 0.179, 10.5 * 0.179))


def test_a_tiff_needs_its_pixel_size_and_takes_the_image_centre_without_an_origin(
    tmp_path: Path,
) -> None:
    image = np.zeros((5, 9), np.uint16)
    path = _tiff(tmp_path / "lateral.tif", image, {"pixel_mm": 0.2, "rescale_slope": 2.0})
    r = read_radiograph(path)
    assert (r.pixel_mm, r.c0, r.r0) == (0.2, 4.0, 2.0) and len(r.notes) == 2
    bare = _tiff(tmp_path / "b" / "lateral.tif", image, None)
    with pytest.raises(InputError, match="no pixel size") as err:
        read_radiograph(bare)
    assert err.value.field == "pixel_mm"


@pytest.mark.parametrize(
    ("sidecar", "field"),
    [
        ({"pixel_mm": -1.0}, "pixel_mm"),
        ({"pixel_mm": 0.2, "c0": "x"}, "c0"),
        ({"pixel_mm": 0.2, "r0": True}, "r0"),
        ({"pixel_mm": 0.2, "rescale_slope": 0}, "rescale_slope"),
    ],
)
def test_bad_sidecar_values_name_their_key(tmp_path: Path, sidecar: dict, field: str) -> None:
    path = _tiff(tmp_path / "frontal.tif", np.zeros((3, 3), np.uint16), sidecar)
    with pytest.raises(InputError) as err:
        read_radiograph(path)
    assert err.value.field == field and "frontal_image.json" in str(err.value)


def test_a_sidecar_that_disagrees_with_the_dicom_is_refused(tmp_path: Path) -> None:
    pytest.importorskip("pydicom")
    from kneepipe.io.dicom import write_eos_dicom

    path = write_eos_dicom(tmp_path / "frontal.dcm", np.zeros((4, 4), np.uint16), pixel_mm=0.179,
                           source_isocentre_mm=987.0, source_detector_mm=1300.0)
    (tmp_path / "frontal_image.json").write_text(json.dumps({"pixel_mm": 0.25}))
    with pytest.raises(InputError, match=r"pixel spacing is 0\.179"):
        read_radiograph(path)


def test_the_subject_layout_finds_dicom_before_tiff(tmp_path: Path) -> None:
    inp = SubjectInputs(tmp_path)
    assert inp.eos_radiograph("EOS_0", "frontal") is None
    _tiff(tmp_path / "eos" / "EOS_0" / "frontal.tif", np.zeros((2, 2), np.uint16), None)
    assert inp.eos_radiograph("EOS_0", "frontal").name == "frontal.tif"
    (tmp_path / "eos" / "EOS_0" / "frontal.dcm").write_bytes(b"")
    assert inp.eos_radiograph("EOS_0", "frontal").name == "frontal.dcm"
    assert inp.eos_radiograph_grid("EOS_0", "frontal").name == "frontal_image.json"


def test_the_qc_overlay_draws_the_radiograph_under_the_outlines(tmp_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from kneepipe.stages.register import draw_radiograph

    image = np.linspace(0.0, 3.0, 40 * 30).reshape(40, 30)
    r = read_radiograph(_tiff(tmp_path / "frontal.tif", image.astype(np.float32),
                              {"pixel_mm": 0.5, "c0": 10.0, "r0": 20.0}))
    fig, ax = plt.subplots()
    draw_radiograph(ax, r)
    (shown,) = ax.images
    assert shown.get_extent() == pytest.approx([-5.25, 9.75, -9.75, 10.25])
    low, high = shown.get_clim()
    assert low == pytest.approx(np.percentile(image, 1)) and high < 3.0
    assert shown.get_zorder() < 1  # under the outlines (lines are at zorder 2)
    plt.close(fig)
