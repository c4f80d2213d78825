"""Selection rule 7 (kneepipe.trochlea.user): a user patch as femur vertex ids."""

from __future__ import annotations

import numpy as np
import pytest

from kneepipe.trochlea.user import vertex_ids_from_patch


@pytest.fixture(scope="module")
def surfaces(knee_surfaces):
    return knee_surfaces


@pytest.fixture(scope="module")
def ml(knee_ml):
    return knee_ml


@pytest.fixture(scope="module")
def selections(knee_selections):
    return knee_selections


def test_vertex_ids_from_patch(surfaces, selections):
    F = surfaces[0]
    ids = selections["efc_medial"].vertex_ids
    # as points (exact copies) and as a patch mesh made of the faces fully inside the selection
    np.testing.assert_array_equal(vertex_ids_from_patch(F, F.vertices[ids], tolerance_mm=1e-6), ids)
    inside = np.isin(F.faces, ids).all(axis=1)
    patch_faces = F.faces[inside]
    used = np.unique(patch_faces)
    remap = -np.ones(len(F.vertices), int)
    remap[used] = np.arange(len(used))
    got = vertex_ids_from_patch(F, F.vertices[used], remap[patch_faces], tolerance_mm=1e-6)
    np.testing.assert_array_equal(got, used)
