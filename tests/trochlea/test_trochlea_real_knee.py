"""The real MRI-derived knee (../shared/real-geometry/opensim-jam-lenhart2015; skips if absent).

Meshes are in METRES in one frame (+x anterior, +y proximal, +z lateral: the z axis stands in for
the epicondylar axis). The patella poses are the measured dynamic-MRI poses of the passive trial
(about 10-46 deg TF flexion), with the patella mesh offset of the README.
"""

from __future__ import annotations

import io
import warnings

import numpy as np
import pytest
import trimesh

from kneepipe.geometry.mesh import Surface
from kneepipe.geometry.transforms import invert_transform, make_transform
from kneepipe.trochlea import axes_from_facets, axis_direction, fit_facet, select_surfaces
from kneepipe.trochlea.axes import fit_policy

ML = np.array([0.0, 0.0, 1.0])
PATELLA_OFFSET_MM = np.array([53.0, 5.0, 4.0])


def _mesh_mm(folder, name):
    m = trimesh.load(folder / name)  # STL triangle soup: merged vertices (process=True)
    return np.asarray(m.vertices) * 1000.0, np.asarray(m.faces)


def _passive_poses(folder, every=3):
    text = (folder / "dynamic_mri" / "passive_body_transformations.sto").read_text()
    body = text.split("endheader\n", 1)[1]
    header = body.splitlines()[0].split("\t")
    rows = np.loadtxt(io.StringIO(body), skiprows=1)

    def pose(row, name):
        i = header.index(f"{name}_T11")
        T = row[i : i + 16].reshape(4, 4).copy()
        T[:3, 3] *= 1000.0
        return T

    off = make_transform(np.eye(3), -PATELLA_OFFSET_MM)
    T_fp, T_ft = {}, {}
    for k, row in enumerate(rows[::every]):
        T_inv = invert_transform(pose(row, "femur_distal_r"))
        T_fp[f"F{k:02d}"] = T_inv @ pose(row, "patella_r") @ off
        T_ft[f"F{k:02d}"] = T_inv @ pose(row, "tibia_proximal_r")
    return T_fp, T_ft


def _analyse(fv, ff, folder):
    F = Surface(fv, ff)
    P = Surface(*_mesh_mm(folder, "patella_bone.stl"))
    T = Surface(*_mesh_mm(folder, "tibia_bone.stl"))
    T_fp, T_ft = _passive_poses(folder)
    flexion = {p: np.degrees(np.arctan2(-Tt[1, 0], Tt[0, 0])) for p, Tt in T_ft.items()}
    ext, flex = min(flexion, key=flexion.get), max(flexion, key=flexion.get)
    sel = select_surfaces(
        F, P, T, T_fp, T_ft, extension_pose=ext, flexion_pose=flex, ml_dir=ML, gap_margin_mm=2.5
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        facets = {
            n: fit_facet(
                F.vertices[s.vertex_ids], F.vertex_normals[s.vertex_ids], ML, **fit_policy(n)
            )
            for n, s in sel.items()
        }
    return sel, facets, axes_from_facets(facets)


@pytest.fixture(scope="module")
def real_result(request):
    from pathlib import Path

    folder = Path(__file__).resolve().parents[2].parent / "shared" / "real-geometry"
    folder = folder / "opensim-jam-lenhart2015"
    if not (folder / "femur_bone.stl").is_file():
        pytest.skip("../shared/real-geometry is not available")
    fv, ff = _mesh_mm(folder, "femur_bone.stl")
    return folder, fv, ff, _analyse(fv, ff, folder)


def _angle_deg(u, v):
    return float(np.degrees(np.arccos(np.clip(u @ v, -1.0, 1.0))))


@pytest.mark.real
def test_real_knee_hinge_axis_and_radii(real_result):
    _, _, _, (sel, facets, axes) = real_result
    # real bones: 4-7 mm of cartilage between them, the gap-relative rule still selects
    for name in ("hinge_medial", "hinge_lateral"):
        assert len(sel[name].vertex_ids) > 200
        for info in sel[name].info.values():
            assert 3.0 < info["min_gap_mm"] < 9.0
    assert _angle_deg(axis_direction(axes["hinge"]), ML) < 10.0  # measured: 3.6 deg
    for name in ("hinge_medial", "hinge_lateral"):
        # measured 16.9 (medial) and 21.8 mm (lateral)
        assert 13.0 < facets[name].cylinder.radius < 40.0, name
    # the other axes are anatomically sensible too (measured 9-15 deg)
    for axis in ("efc", "ffc", "tf_extension", "tf_flexion"):
        assert _angle_deg(axis_direction(axes[axis]), ML) < 20.0, axis
    # medial centre is medial
    for entry in axes.values():
        assert entry["medial_centre"][2] < 0 < entry["lateral_centre"][2]


@pytest.mark.real
@pytest.mark.slow
def test_real_knee_stable_under_resampling(real_result):
    folder, fv, ff, (_, facets, axes) = real_result
    fine = trimesh.Trimesh(fv, ff, process=False).subdivide()  # 4x the faces, same surface
    _, facets2, axes2 = _analyse(np.asarray(fine.vertices), np.asarray(fine.faces), folder)
    for axis in axes:
        # measured: PF axes 0.06-0.16 deg, tf_flexion 0.12, tf_extension 1.3 deg (its
        # ML-constrained distal-condyle circles have radii of 43-55 mm: a 0.4-0.6 mm centre
        # shift over the ~40 mm between them)
        limit = 1.5 if axis.startswith("tf_") else 1.0
        assert _angle_deg(axis_direction(axes[axis]), axis_direction(axes2[axis])) < limit, axis
        for side in ("medial_centre", "lateral_centre"):
            shift = np.linalg.norm(np.subtract(axes[axis][side], axes2[axis][side]))
            assert shift < 1.0, (axis, side, shift)
    for name in ("hinge_medial", "hinge_lateral"):
        assert abs(facets[name].cylinder.radius - facets2[name].cylinder.radius) < 1.0
