"""Undistortion from CameraInfo calibration: known answers and refusals."""

import cv2
import numpy as np
import pytest

from tcsfm_ros.data.undistort import Undistorter

K = [500.0, 0.0, 319.5, 0.0, 500.0, 239.5, 0.0, 0.0, 1.0]
P = [480.0, 0.0, 320.0, 0.0, 0.0, 480.0, 240.0, 0.0, 0.0, 0.0, 1.0, 0.0]
D = [-0.28, 0.07, 0.0002, -0.0001, 0.0]


def test_zero_distortion_passes_through_with_k():
    undistorter = Undistorter(K, P, [0.0] * 5, 'plumb_bob', 640, 480)
    image = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    assert undistorter.undistort(image) is image
    assert (undistorter.intrinsics.fx, undistorter.intrinsics.cx) == (500.0, 319.5)


def test_a_distorted_dot_lands_where_the_pinhole_p_puts_it():
    undistorter = Undistorter(K, P, D, 'plumb_bob', 640, 480)
    assert (undistorter.intrinsics.fx, undistorter.intrinsics.cx) == (480.0, 320.0)
    ray = np.array([[[0.25, -0.15, 1.0]]])
    distorted, _ = cv2.projectPoints(ray, np.zeros(3), np.zeros(3), np.array(K).reshape(3, 3),
                                     np.array(D))
    u, v = distorted.reshape(2)
    image = np.zeros((480, 640), np.uint8)
    cv2.circle(image, (int(round(u)), int(round(v))), 3, 255, -1)
    out = undistorter.undistort(image).astype(np.float64)
    rows, cols = np.nonzero(out > 64)
    weights = out[rows, cols]
    found = np.array([np.average(cols, weights=weights), np.average(rows, weights=weights)])
    expected = np.array([480.0 * 0.25 + 320.0, 480.0 * -0.15 + 240.0])
    assert np.abs(found - expected).max() < 1.0  # the dot was drawn at the rounded pixel


def test_refusals_name_the_problem():
    with pytest.raises(ValueError, match='distortion model'):
        Undistorter(K, P, D, 'unknown_model', 640, 480)
    with pytest.raises(ValueError, match='zero size'):
        Undistorter(K, P, D, 'plumb_bob', 0, 480)
    with pytest.raises(ValueError, match='is 320x240 but camera_info is 640x480'):
        Undistorter(K, P, D, 'plumb_bob', 640, 480).undistort(np.zeros((240, 320), np.uint8))
