"""kneepipe.io.volumes: NIfTI and NRRD label volumes -> surfaces in scanner millimetres."""

from __future__ import annotations

from pathlib import Path

import nibabel as nib
import nrrd
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kneepipe.errors import InputError
from kneepipe.io.volumes import read_label_volume, surface_from_labels, volume_info

SHAPE = (40, 44, 36)
CENTRE_IDX = np.array([20.0, 22.0, 18.0])
RADIUS_MM = 12.0
SPACING = np.array([0.8, 0.9, 1.1])
ORIGIN = np.array([-30.0, 12.5, 100.0])


def _labels() -> np.ndarray:
    """An ellipsoid in index space that is a 12 mm sphere in mm (label 1) plus a blob (3)."""
    g = np.stack(np.meshgrid(*[np.arange(n) for n in SHAPE], indexing="ij"), axis=-1)
    d_mm = (g - CENTRE_IDX) * SPACING
    lab = np.zeros(SHAPE, np.int16)
    lab[np.linalg.norm(d_mm, axis=-1) <= RADIUS_MM] = 1
    lab[3:8, 3:8, 3:8] = 3
    return lab


def _affine() -> np.ndarray:
    A = np.diag([*SPACING, 1.0])
    A[:3, 3] = ORIGIN
    return A


def _centre_mm() -> np.ndarray:
    return ORIGIN + CENTRE_IDX * SPACING


def _check_sphere(mesh, rep) -> None:
    # marching cubes on a voxelised sphere: centre within half a voxel, volume within 5 %
    np.testing.assert_allclose(mesh.vertices.mean(axis=0), _centre_mm(), atol=0.5)
    r = np.linalg.norm(mesh.vertices - _centre_mm(), axis=1)
    assert abs(r.mean() - RADIUS_MM) < 0.6
    assert rep.watertight
    assert rep.volume_mm3 == pytest.approx(4 / 3 * np.pi * RADIUS_MM**3, rel=0.05)


@pytest.mark.parametrize("name", ["labels.nii.gz", "labels.nii"])
def test_nifti_surface_in_mm(tmp_path: Path, name: str) -> None:
    nib.save(nib.Nifti1Image(_labels(), _affine()), tmp_path / name)
    vol = read_label_volume(tmp_path / name)
    assert vol.frame == "RAS" and vol.present_labels() == [1, 3]
    np.testing.assert_allclose(vol.voxel_size_mm, SPACING, rtol=1e-6)
    mesh, rep = surface_from_labels(vol, 1, bone="patella")
    _check_sphere(mesh, rep)
    assert rep.repairs == []  # marching cubes output is already outward and merged
    assert volume_info(vol)["shape"] == list(SHAPE)


def test_nifti_flipped_axis_keeps_outward_normals(tmp_path: Path) -> None:
    A = _affine()
    A[0, 0] = -SPACING[0]  # radiological storage: x index runs to the left
    nib.save(nib.Nifti1Image(_labels(), A), tmp_path / "labels.nii")
    mesh, rep = surface_from_labels(read_label_volume(tmp_path / "labels.nii"), 1, bone="patella")
    assert rep.volume_mm3 > 0
    expected = A[:3, :3] @ CENTRE_IDX + A[:3, 3]
    np.testing.assert_allclose(mesh.vertices.mean(axis=0), expected, atol=0.5)


def test_nifti_metre_units_converted(tmp_path: Path) -> None:
    A = _affine()
    A[:3] /= 1000.0
    img = nib.Nifti1Image(_labels(), A)
    img.header.set_xyzt_units("meter")
    nib.save(img, tmp_path / "labels.nii")
    vol = read_label_volume(tmp_path / "labels.nii")
    assert any("converted" in n for n in vol.notes)
    _check_sphere(*surface_from_labels(vol, 1, bone="patella"))


def test_nrrd_lps_with_oblique_directions(tmp_path: Path) -> None:
    """space directions row a = mm step of axis a; LPS is converted to RAS (x, y negated)."""
    c, s = np.cos(0.3), np.sin(0.3)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    dirs = (R * SPACING).T  # rows: direction * spacing of each index axis
    header = {"space": "left-posterior-superior", "space directions": dirs,
              "space origin": ORIGIN}
    nrrd.write(str(tmp_path / "labels.nrrd"), _labels(), header)
    vol = read_label_volume(tmp_path / "labels.nrrd")
    assert vol.frame == "RAS" and any("LPS" in n for n in vol.notes)
    ras_from_lps = np.diag([-1.0, -1.0, 1.0])
    np.testing.assert_allclose(vol.T_mm_index[:3, :3], ras_from_lps @ dirs.T)
    mesh, rep = surface_from_labels(vol, 1, bone="patella")
    expected = ras_from_lps @ (ORIGIN + dirs.T @ CENTRE_IDX)
    np.testing.assert_allclose(mesh.vertices.mean(axis=0), expected, atol=0.5)
    assert rep.volume_mm3 == pytest.approx(4 / 3 * np.pi * RADIUS_MM**3, rel=0.05)


def test_nrrd_spacings_only(tmp_path: Path) -> None:
    nrrd.write(str(tmp_path / "labels.nrrd"), _labels(), {"spacings": SPACING})
    vol = read_label_volume(tmp_path / "labels.nrrd")
    np.testing.assert_allclose(vol.T_mm_index[:3, 3], 0.0)
    mesh, _ = surface_from_labels(vol, 1, bone="patella")
    np.testing.assert_allclose(mesh.vertices.mean(axis=0), CENTRE_IDX * SPACING, atol=0.5)


def test_nrrd_left_handed_space_refused(tmp_path: Path) -> None:
    nrrd.write(str(tmp_path / "labels.nrrd"), _labels(),
               {"space": "left-anterior-superior", "space directions": np.diag(SPACING)})
    with pytest.raises(InputError, match="left-handed"):
        read_label_volume(tmp_path / "labels.nrrd")


def test_smoothing_keeps_volume(tmp_path: Path) -> None:
    nib.save(nib.Nifti1Image(_labels(), _affine()), tmp_path / "labels.nii")
    vol = read_label_volume(tmp_path / "labels.nii")
    _, raw = surface_from_labels(vol, 1, bone="patella")
    _mesh, rep = surface_from_labels(vol, 1, bone="patella", smoothing_iterations=10)
    assert rep.volume_mm3 == pytest.approx(raw.volume_mm3, rel=0.02)  # Taubin: ~volume-preserving
    assert any("Taubin" in r for r in rep.repairs)


def test_missing_label_names_label_and_bone(tmp_path: Path) -> None:
    nib.save(nib.Nifti1Image(_labels(), _affine()), tmp_path / "labels.nii.gz")
    vol = read_label_volume(tmp_path / "labels.nii.gz")
    with pytest.raises(InputError, match=r"label 2 \(tibia\).*present: \[1, 3\]") as err:
        surface_from_labels(vol, 2, bone="tibia", path=tmp_path / "labels.nii.gz")
    assert err.value.field == "import.label_map.tibia"
    assert err.value.path == tmp_path / "labels.nii.gz"


def test_grey_level_volume_refused(tmp_path: Path) -> None:
    nib.save(nib.Nifti1Image(np.random.default_rng(0).random(SHAPE).astype(np.float32),
                             _affine()), tmp_path / "labels.nii")
    with pytest.raises(InputError, match="not integer labels"):
        read_label_volume(tmp_path / "labels.nii")


def test_truncated_nifti(tmp_path: Path) -> None:
    nib.save(nib.Nifti1Image(_labels(), _affine()), tmp_path / "full.nii")
    data = (tmp_path / "full.nii").read_bytes()
    (tmp_path / "labels.nii").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="NIfTI"):
        read_label_volume(tmp_path / "labels.nii")


def test_not_3d_refused(tmp_path: Path) -> None:
    nib.save(nib.Nifti1Image(np.zeros((4, 5), np.int16), np.eye(4)), tmp_path / "labels.nii")
    with pytest.raises(InputError, match="3-D"):
        read_label_volume(tmp_path / "labels.nii")


@pytest.mark.parametrize("name", ["labels.nii", "labels.nii.gz", "labels.nrrd"])
@settings(max_examples=50, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(head=st.sampled_from([b"", b"NRRD0005\n", b"\x1f\x8b\x08\x00", b"\\\x01\x00\x00"]),
       body=st.binary(max_size=600))
def test_garbage_raises_input_error(tmp_path: Path, name: str, head: bytes, body: bytes) -> None:
    path = tmp_path / name
    path.write_bytes(head + body)
    try:
        vol = read_label_volume(path)
    except InputError:
        return
    for label in vol.present_labels()[:2]:  # a garbage file that parses must still not crash
        try:
            surface_from_labels(vol, label, bone="femur")
        except InputError:
            pass
