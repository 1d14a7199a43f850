"""Undistortion from CameraInfo calibration: known answers and refusals."""

import re

import cv2
import numpy as np
import pytest

from tcsfm_ros.camera.undistort import inversion_problem, Undistorter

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


# --- validation (issue 23): the one place the node and tcsfm replay refuse a camera model ----

NAN, INF = float('nan'), float('inf')
#: The shared Udacity highway camera (real_video/udacity_highway_clip/camera_info.yaml).
UDACITY_K = [1156.456837, 0.0, 671.319072, 0.0, 1151.266506, 389.217325, 0.0, 0.0, 1.0]
UDACITY_D = [-0.24667040, -0.02544146, -0.00067026, 0.00013402, 0.01066627]
ABSURD_D = [50.0, -80.0, 0.0, 0.0, 100.0]


@pytest.mark.parametrize('field,value,message', [
    ('k', [NAN] * 9, r'K is not finite: \[nan, nan'),
    ('k', [INF] + K[1:], r'K is not finite: \[inf, 0'),
    ('p', P[:3] + [NAN] + P[4:], r'P is not finite: \[480, 0, 320, nan'),
    ('d', [NAN] * 5, r'D is not finite: \[nan, nan, nan, nan, nan\]'),
    ('d', [INF, 0.0, 0.0, 0.0, 0.0], r'D is not finite: \[inf, 0'),
    ('r', [NAN] * 9, r'R is not finite'),
])
def test_non_finite_calibration_is_refused_naming_the_matrix(field, value, message):
    fields = {'k': K, 'p': P, 'd': [0.0] * 5, 'distortion_model': 'plumb_bob', 'width': 640,
              'height': 480, 'r': [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]}
    fields[field] = value
    with pytest.raises(ValueError, match=message):
        Undistorter(**fields)


def test_unset_r_and_k_are_still_accepted():
    assert Undistorter(K, P, D, 'plumb_bob', 640, 480, r=[0.0] * 9).distorted  # R unset: zeros
    assert Undistorter([0.0] * 9, P, [0.0] * 5, 'plumb_bob', 640, 480).intrinsics.fx == 480.0
    with pytest.raises(ValueError, match='Intrinsics.fx must be a positive'):
        Undistorter([-500.0] + K[1:], None, [0.0] * 5, 'plumb_bob', 640, 480)  # fx < 0


def test_the_udacity_camera_inverts_at_full_and_at_quarter_size():
    full = Undistorter(UDACITY_K, None, UDACITY_D, 'plumb_bob', 1280, 720)
    assert full.distorted and full.intrinsics.fx == pytest.approx(1156.456837)
    quarter = [v / 4 for v in UDACITY_K[:8]] + [1.0]
    quarter[5] += 30.0  # 320x180 centred in 320x240
    assert Undistorter(quarter, None, UDACITY_D, 'plumb_bob', 320, 240).distorted


@pytest.mark.parametrize('model,d,problem,suspect', [
    ('plumb_bob', ABSURD_D, '87 % of the undistorted image has no source pixel in the image '
     r'\(at most 20 % allowed\)', r'k1 = 50 looks wrong \(a guess: its term moves the image '
     'corner most'),
    ('plumb_bob', [0.5, 0.0, 0.0, 0.0, 0.0], '21 % of the undistorted image has no source',
     r'k1 = 0.5 looks wrong \(without it the distortion inverts\)'),
    ('plumb_bob', [-1.0, 0.0, 0.0, 0.0, 0.0], r'it folds back along rows \(1.9 %',
     'k1 = -1 looks wrong'),
    ('plumb_bob', [-0.25, 0.0, 0.5, 0.0, 0.0], 'it folds back along columns',
     r'p1 = 0.5 looks wrong \(without it'),
    ('rational_polynomial', [-0.25, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -20.0], 'no source pixel',
     r'k6 = -20 looks wrong \(without it'),
    ('equidistant', [50.0, -80.0, 0.0, 100.0], 'no source pixel', 'k1 = 50 looks wrong'),
])
def test_a_distortion_that_does_not_invert_is_refused_naming_a_coefficient(model, d, problem,
                                                                           suspect):
    quarter = [v / 4 for v in UDACITY_K[:8]] + [1.0]
    quarter[5] += 30.0
    with pytest.raises(ValueError) as refused:
        Undistorter(quarter, None, d, model, 320, 240)
    message = str(refused.value)
    assert message.startswith(f'the {model} distortion D = [')
    assert 'does not invert over the 320x240 image' in message
    assert re.search(problem, message) and re.search(suspect, message), message


def test_inversion_problem_known_answers():
    rows, cols = np.mgrid[0:10, 0:20].astype(np.float32)
    assert inversion_problem((cols, rows), (20, 10)) == ''
    shifted = inversion_problem((cols + 5.0, rows), (20, 10))  # columns 15..19 leave
    assert shifted.startswith('25 % of the undistorted image has no source pixel')
    assert inversion_problem((cols + 3.0, rows), (20, 10)) == ''  # 15 %: allowed
    folded = cols.copy()
    folded[:, 10:] = 19.0 - cols[:, 10:]  # the right half mirrors back
    assert inversion_problem((folded, rows), (20, 10)).startswith('it folds back along rows')
    upside_down = 9.0 - rows
    assert inversion_problem((cols, upside_down), (20, 10)).startswith(
        'it folds back along columns (100.0 %')
    nan = cols.copy()
    nan[:3] = np.nan
    assert inversion_problem((nan, rows), (20, 10)).startswith('30 %')
