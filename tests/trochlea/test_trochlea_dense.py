"""Selection rule 6 (kneepipe.trochlea.dense): dense face samples."""

from __future__ import annotations

import numpy as np
import pytest

from kneepipe.trochlea.dense import dense_patch, face_samples, first_in_each_cell
from kneepipe.trochlea.selection import select_surfaces


@pytest.fixture(scope="module")
def surfaces(knee_surfaces):
    return knee_surfaces


@pytest.fixture(scope="module")
def ml(knee_ml):
    return knee_ml


def test_dense_refinement_samples_the_selected_faces(knee, surfaces, ml):
    # rule 6: the refined patch (this mesh is already fine: about one sample per vertex) lies
    # on the selected side and satisfies the same gap rule (within the side's smallest sample
    # gap + margin)
    from kneepipe.geometry.mesh import distances_to_posed_surface

    F, P, _ = surfaces
    poses = {p: knee.T_femur_patella(a) for p, a in knee.patella_angle.items()}
    sel = select_surfaces(
        F,
        P,
        None,
        poses,
        {},
        extension_pose="EOS_0",
        flexion_pose="EOS_90",
        ml_dir=ml,
        gap_margin_mm=1.5,
        dense_spacing_mm=0.5,
    )
    for side in ("medial", "lateral"):
        s = sel[f"efc_{side}"]
        pts, nrm = s.dense_points, s.dense_normals
        assert len(pts) > 0.5 * len(s.vertex_ids)
        np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-9)
        s0 = s.info["EOS_0"]["groove_s_mm"]
        m = ml / np.linalg.norm(ml)
        assert np.all((pts @ m < s0) if side == "medial" else (pts @ m >= s0))
        d, _, _ = distances_to_posed_surface(pts, P, poses["EOS_0"])
        assert d.max() - d.min() <= 1.5 + 1e-6
    # without the option there are no dense points
    base = select_surfaces(
        F,
        P,
        None,
        poses,
        {},
        extension_pose="EOS_0",
        flexion_pose="EOS_90",
        ml_dir=ml,
        gap_margin_mm=1.5,
    )
    assert base["efc_medial"].dense_points is None


def test_dense_query_cutoff_never_changes_the_patch(knee, surfaces, ml):
    # rule 6: the closest-point cut-off is for speed only; a cut-off below the side's smallest
    # sample distance + margin makes dense_patch query that pose again without one
    F, P, _ = surfaces
    T = knee.T_femur_patella(knee.patella_angle["EOS_0"])
    sel = select_surfaces(
        F,
        P,
        None,
        {"EOS_0": T, "EOS_90": knee.T_femur_patella(knee.patella_angle["EOS_90"])},
        {},
        extension_pose="EOS_0",
        flexion_pose="EOS_90",
        ml_dir=ml,
        gap_margin_mm=1.5,
    )
    s = sel["efc_medial"]
    kw = dict(margin_mm=1.5, ml_dir=ml, s0=s.info["EOS_0"]["groove_s_mm"], medial=True)
    ref = dense_patch(F, s.vertex_ids, [(P, T)], **kw)
    assert len(ref[0]) > 100
    threshold = s.info["EOS_0"]["medial"]["threshold_mm"]
    for cut in (threshold + 1.0, 0.1, float("inf")):
        got = dense_patch(F, s.vertex_ids, [(P, T)], **kw, max_distance_mm=[cut])
        np.testing.assert_array_equal(got[0], ref[0])
        np.testing.assert_array_equal(got[1], ref[1])
        assert got[2] == ref[2]
        np.testing.assert_array_equal(got[3], ref[3])


def test_first_in_each_cell_is_numpy_rowwise_unique():
    rng = np.random.default_rng(8)
    for n in (0, 1, 7, 5000):
        cells = np.floor(rng.normal(0, 6, (n, 3)) / 0.5).astype(np.int64)
        if n:
            _, ref = np.unique(cells, axis=0, return_index=True)
        else:
            ref = np.zeros(0, dtype=np.int64)
        np.testing.assert_array_equal(first_in_each_cell(cells), np.sort(ref))


def test_face_samples_lie_on_a_sphere_and_cover_its_faces_once():
    # Phong samples of an icosphere (radius 20 mm, edges up to 3.3 mm): flat samples would lie
    # up to 0.09 mm inside (the sag at a face centre), the Phong mean is exact to fourth order
    import trimesh

    from kneepipe.geometry.mesh import Surface

    mesh = trimesh.creation.icosphere(subdivisions=3, radius=20.0)
    F = Surface(mesh.vertices, mesh.faces)
    pts, nrm, per_sample = face_samples(F, np.arange(len(F.vertices)), 0.5)
    r = np.linalg.norm(pts, axis=1)
    assert np.abs(r - 20.0).max() < 0.02
    np.testing.assert_allclose(np.einsum("ij,ij->i", nrm, pts / r[:, None]), 1.0, atol=1e-3)
    np.testing.assert_allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-12)
    assert len(pts) * per_sample == pytest.approx(mesh.area, rel=1e-12)
    cells = np.floor(pts / 0.5).astype(np.int64)
    assert len(np.unique(cells, axis=0)) == len(pts)  # one sample per 0.5 mm cube
    # samples of one vertex's faces only: inside the one-ring of faces around it
    one, _, _ = face_samples(F, [0], 0.5)
    assert 0 < len(one) < len(pts) / 50
    assert np.linalg.norm(one - F.vertices[0], axis=1).max() <= F.max_edge_mm + 1e-9
