"""Selection rule 5 (kneepipe.trochlea.window): the condylar arc window."""

from __future__ import annotations

import numpy as np
import pytest

from kneepipe.trochlea.window import sagittal_window

ML = np.array([0.0, 0.0, 1.0])


def test_condylar_window_follows_the_plateau_direction():
    # points on an arc about the z axis from phi = 120 to 240 deg; the plateau faces -x
    # (outward tibial normal +x), so the window centres on phi = 180 deg whatever vertex is
    # closest (here the distances make phi = 231 deg the closest point)
    phi = np.radians(np.arange(121.0, 240.0, 2.0))
    pts = np.column_stack([22.0 * np.cos(phi), 22.0 * np.sin(phi), np.zeros_like(phi)])
    d = np.abs(np.degrees(phi) - 231.0)
    normals = np.tile([1.0, 0.0, 0.0], (len(phi), 1))
    by_plateau = sagittal_window(pts, d, [0, 0, 1.0], [0, 0, 0], 30.0, facing_normals=normals)
    by_closest = sagittal_window(pts, d, [0, 0, 1.0], [0, 0, 0], 30.0)
    deg = np.degrees(phi)
    np.testing.assert_array_equal(by_plateau, np.abs(deg - 180.0) <= 30.0 + 1e-9)
    np.testing.assert_array_equal(by_closest, np.abs(deg - 231.0) <= 30.0 + 1e-9)


def test_sagittal_window_drops_surfaces_far_from_the_contact():
    phi = np.radians(np.array([-180.0, -150.0, -215.0, -120.0, -250.0]))
    pts = np.column_stack([20 * np.cos(phi), 20 * np.sin(phi), np.zeros(5)])
    d = np.array([4.0, 5.0, 5.0, 6.0, 6.0])
    keep = sagittal_window(pts, d, ML, np.zeros(3), 45.0)
    assert keep.tolist() == [True, True, True, False, False]


def test_window_is_the_analytic_arc_in_any_frame():
    # a condyle of sagittal radius R about an epicondylar axis of arbitrary direction and
    # position, facing a flat plateau: the points within ``margin`` of the closest approach are
    # those within acos(1 - margin / R) of it, and a window of that half-width about the
    # direction the plateau faces keeps exactly them (27.6 deg for R = 22 mm, margin 2.5 mm)
    from kneepipe.geometry.transforms import axis_angle_matrix

    R, margin = 22.0, 2.5
    half = np.degrees(np.arccos(1.0 - margin / R))
    assert half == pytest.approx(27.58, abs=0.01)
    rot = axis_angle_matrix(np.array([1.0, 2.0, 0.5]) / np.linalg.norm([1.0, 2.0, 0.5]), 0.7)
    ml, e1 = rot @ [0.0, 0.0, 1.0], rot @ [1.0, 0.0, 0.0]
    e2 = np.cross(ml, e1)
    centre = np.array([10.0, -4.0, 7.0])
    phi = np.radians(np.arange(-89.5, 90.0, 1.0))  # sagittal angle from the contact direction
    pts = centre + R * (np.outer(np.cos(phi), e1) + np.outer(np.sin(phi), e2)) + 3.0 * ml
    # the plateau below the contact point, its outward normal -e1; distance to it:
    dist = 1.0 + R * (1.0 - np.cos(phi))
    tibia_normals = np.tile(-e1, (len(phi), 1))
    keep = sagittal_window(pts, dist, ml, centre, half, facing_normals=tibia_normals)
    np.testing.assert_array_equal(keep, dist - dist.min() <= margin + 1e-9)
    # the axis direction's sign and the point chosen on the axis do not matter
    again = sagittal_window(pts, dist, -ml, centre - 40.0 * ml, half, facing_normals=tibia_normals)
    np.testing.assert_array_equal(again, keep)
    assert sagittal_window(np.zeros((0, 3)), np.zeros(0), ml, centre, half).shape == (0,)
