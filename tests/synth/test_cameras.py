"""Camera rigs and lens distortion: OpenCV's model, its inverse, static cameras stand still."""

from __future__ import annotations

import cv2
import numpy as np

from mbw.synth.cameras import CameraRig, distort, lens_distortion, static_cameras, undistort

K = np.array([[400.0, 0.0, 161.0], [0.0, 400.0, 118.0], [0.0, 0.0, 1.0]])


def test_distort_matches_opencv_and_undistort_inverts_it() -> None:
    d = np.array([-0.15, 0.04, 6e-4, -4e-4, 0.0])
    uv = np.random.default_rng(0).uniform(0, 320, (60, 2))
    rays = np.c_[(uv - K[:2, 2]) / 400.0, np.ones(60)]
    ref = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K, d)[0][:, 0]
    np.testing.assert_allclose(distort(uv, K, d), ref, atol=1e-9)
    np.testing.assert_allclose(undistort(distort(uv, K, d), K, d), uv, atol=1e-6)


def test_pinhole_rig_has_no_distortion_and_draws_nothing() -> None:
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    assert not lens_distortion(3, CameraRig(), rng).any()
    assert rng.bit_generator.state == state  # the quadruped's scenes are unchanged by lenses
    d = lens_distortion(3, CameraRig(k1=(-0.2, -0.1)), rng)
    assert ((d[:, 0] >= -0.2) & (d[:, 0] <= -0.1)).all() and (d[:, 1] > 0).all()


def test_static_cameras_stand_still_and_see_the_target() -> None:
    target = np.zeros((50, 3)) + np.array([0.2, -0.1, 0.9])
    rig = CameraRig(distance=(4.0, 5.0), height=(1.0, 2.0), focal=(0.9, 1.0), aim_height=0.9)
    Kc, R, t, c = static_cameras(target, 3, (320, 240), np.random.default_rng(1), rig)
    assert np.ptp(R, axis=0).max() == 0 and np.ptp(t, axis=0).max() == 0
    d = np.linalg.norm(c[0, :, :2] - target[0, :2], axis=-1)
    assert ((d > 3.9) & (d < 5.1)).all()
    x = np.einsum("vij,j->vi", R[0], target[0]) + t[0]
    uv = np.einsum("vij,vj->vi", Kc, x)
    uv = uv[:, :2] / uv[:, 2:]
    assert (x[:, 2] > 0).all() and (np.abs(uv - [160, 120]) < 40).all()
