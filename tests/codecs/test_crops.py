"""Crop geometry: squared boxes, affine maps both ways, resampling that moves pixels like points."""


import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mbw.codecs.crops import apply_affine, crop_matrix, invert_affine, square_box, warp_crop


def test_square_box_and_crop_matrix():
    centre, side = square_box(np.array([10.0, 20.0, 50.0, 40.0]), margin=0.25)
    assert np.allclose(centre, [30, 30]) and np.isclose(side, 60)
    M = crop_matrix(centre, float(side), 64)
    # the square (centre +- side/2) lands on the crop's outer pixel edges
    corners = apply_affine(M[:2], np.array([[0.0, 0.0], [60.0, 60.0]]))
    assert np.allclose(corners, [[-0.5, -0.5], [63.5, 63.5]])
    assert np.allclose(apply_affine(M[:2], centre[None]), [[31.5, 31.5]])
    # a single point still gives a usable crop
    _, tiny = square_box(np.array([5.0, 5.0, 5.0, 5.0]))
    assert tiny >= 16


@settings(max_examples=30, deadline=None)
@given(st.floats(0.5, 3.0), st.floats(-np.pi, np.pi), st.floats(-50, 50), st.floats(-50, 50), st.booleans())
def test_affine_inverse_round_trip(scale, angle, tx, ty, mirror):
    c, s = np.cos(angle) * scale, np.sin(angle) * scale
    A = np.array([[c * (-1 if mirror else 1), -s, tx], [s * (-1 if mirror else 1), c, ty]])
    pts = np.random.default_rng(1).uniform(-100, 100, (7, 2))
    back = apply_affine(invert_affine(A), apply_affine(A, pts))
    assert np.allclose(back, pts, atol=1e-9)
    assert np.allclose(apply_affine(A, apply_affine(invert_affine(A), pts)), pts, atol=1e-9)


def test_warp_crop_moves_pixels_like_points():
    img = np.zeros((300, 400, 3), np.uint8)
    img[150, 220] = 255
    for side in (40.0, 250.0):  # upsampling and a >2x shrink (area-averaged first)
        M = crop_matrix(np.array([210.0, 140.0]), side, 32)
        crop = warp_crop(img, M[:2], 32).astype(float)
        peak = np.unravel_index(crop[..., 0].argmax(), crop.shape[:2])
        expect = apply_affine(M[:2], np.array([[220.0, 150.0]]))[0]
        assert np.hypot(peak[1] - expect[0], peak[0] - expect[1]) <= 1.0
