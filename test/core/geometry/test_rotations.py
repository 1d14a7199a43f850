"""Known-answer tests of the rotation matrix <-> quaternion / rotation-vector conversions."""

import math

import numpy as np
import pytest
import torch

from tcsfm_ros.core.geometry import rotations, se3
from tcsfm_ros.core.geometry.rotations import (matrix_to_pose, matrix_to_quaternion,
                                               pose_to_matrix, quaternion_to_matrix, slerp)

H = math.sqrt(0.5)

# (rotation matrix, quaternion x y z w) for 90 degrees about x, y, z and the 180 degree cases.
KNOWN = [
    (np.eye(3), [0, 0, 0, 1]),
    ([[1, 0, 0], [0, 0, -1], [0, 1, 0]], [H, 0, 0, H]),
    ([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], [0, H, 0, H]),
    ([[0, -1, 0], [1, 0, 0], [0, 0, 1]], [0, 0, H, H]),
    ([[1, 0, 0], [0, -1, 0], [0, 0, -1]], [1, 0, 0, 0]),
    ([[-1, 0, 0], [0, 1, 0], [0, 0, -1]], [0, 1, 0, 0]),
    ([[-1, 0, 0], [0, -1, 0], [0, 0, 1]], [0, 0, 1, 0]),
    # 180 degrees about (1, 1, 0) / sqrt(2): R = 2 n n^T - I
    ([[0, 1, 0], [1, 0, 0], [0, 0, -1]], [H, H, 0, 0]),
]


def _random_rotations(n, seed=0):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return quaternion_to_matrix(q), q / np.linalg.norm(q, axis=1, keepdims=True)


@pytest.mark.parametrize('matrix,quaternion', KNOWN)
def test_known_answers(matrix, quaternion):
    matrix = np.asarray(matrix, dtype=np.float64)
    np.testing.assert_allclose(quaternion_to_matrix(quaternion), matrix, atol=1e-15)
    q = matrix_to_quaternion(matrix)
    # for 180 degrees (w = 0) q and -q are both valid; compare up to sign there
    sign = 1.0 if quaternion[3] > 0 else np.sign(np.dot(q, quaternion))
    np.testing.assert_allclose(sign * q, quaternion, atol=1e-15)


def test_rotation_sense_is_right_handed():
    # 90 degrees about z maps x onto y
    rot = quaternion_to_matrix([0, 0, math.sin(math.pi / 4), math.cos(math.pi / 4)])
    np.testing.assert_allclose(rot @ [1, 0, 0], [0, 1, 0], atol=1e-15)


def test_round_trips_on_random_rotations():
    rot, q = _random_rotations(500)
    q_back = matrix_to_quaternion(rot)
    assert np.all(q_back[:, 3] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q_back, axis=1), 1.0, atol=1e-15)
    np.testing.assert_allclose(np.abs(np.sum(q_back * q, axis=1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(quaternion_to_matrix(q_back), rot, atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-13)
    identity = np.broadcast_to(np.eye(3), rot.shape)
    np.testing.assert_allclose(rot @ np.swapaxes(rot, -1, -2), identity, atol=1e-14)


def test_near_180_degrees_is_accurate():
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    for angle in (math.pi - 1e-9, math.pi, math.pi - 1e-4):
        q = np.concatenate([axis * math.sin(angle / 2), [math.cos(angle / 2)]])
        back = matrix_to_quaternion(quaternion_to_matrix(q))
        assert back[3] >= 0
        assert abs(abs(np.dot(back, q)) - 1.0) < 1e-12


def test_w_is_non_negative_and_sign_is_irrelevant():
    rot, q = _random_rotations(50, seed=1)
    np.testing.assert_allclose(quaternion_to_matrix(-q), rot, atol=1e-15)
    assert np.all(matrix_to_quaternion(rot)[:, 3] >= 0)


def test_batch_shapes():
    rot, _ = _random_rotations(24, seed=2)
    batch = rot.reshape(2, 3, 4, 3, 3)
    q = matrix_to_quaternion(batch)
    assert q.shape == (2, 3, 4, 4)
    np.testing.assert_allclose(q.reshape(24, 4), matrix_to_quaternion(rot))
    assert quaternion_to_matrix(q).shape == (2, 3, 4, 3, 3)
    assert matrix_to_quaternion(np.eye(3)).shape == (4,)
    assert quaternion_to_matrix([0, 0, 0, 1]).shape == (3, 3)
    assert matrix_to_quaternion(np.zeros((0, 3, 3))).shape == (0, 4)


def test_quaternion_is_normalised_and_zero_refused():
    np.testing.assert_allclose(quaternion_to_matrix([0, 0, 0, 5.0]), np.eye(3))
    with pytest.raises(ValueError, match='zero quaternion'):
        quaternion_to_matrix([0, 0, 0, 0])
    with pytest.raises(ValueError, match='zero quaternion'):
        quaternion_to_matrix([[0, 0, 0, 1], [0, 0, 0, 0]])
    with pytest.raises(ValueError):
        quaternion_to_matrix([0, 0, 1])
    with pytest.raises(ValueError):
        matrix_to_quaternion(np.eye(4))


def test_pose_round_trip():
    rot, q = _random_rotations(1, seed=3)
    t = np.array([1.5, -2.0, 0.25])
    pose = pose_to_matrix(t, q[0])
    assert pose.shape == (4, 4)
    np.testing.assert_allclose(pose[:3, :3], rot[0])
    np.testing.assert_allclose(pose[:3, 3], t)
    np.testing.assert_array_equal(pose[3], [0, 0, 0, 1])
    t_back, q_back = matrix_to_pose(pose)
    np.testing.assert_allclose(t_back, t)
    np.testing.assert_allclose(q_back, q[0] * np.sign(q[0, 3]), atol=1e-15)
    with pytest.raises(ValueError):
        matrix_to_pose(np.eye(3))


def _about_z(angle):
    return np.array([0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2)])


def test_slerp_known_answers():
    identity = np.array([0.0, 0.0, 0.0, 1.0])
    np.testing.assert_allclose(slerp(identity, _about_z(math.pi / 2), 0.5),
                               _about_z(math.pi / 4), atol=1e-15)
    np.testing.assert_allclose(slerp(identity, _about_z(2.0), 0.25), _about_z(0.5),
                               atol=1e-15)
    np.testing.assert_allclose(slerp(identity, _about_z(2.0), 0.0), identity, atol=1e-15)
    np.testing.assert_allclose(slerp(identity, _about_z(2.0), 1.0), _about_z(2.0), atol=1e-15)
    # the shortest arc: -q is the same rotation
    np.testing.assert_allclose(slerp(identity, -_about_z(1.0), 0.5), _about_z(0.5),
                               atol=1e-15)
    # nearly parallel: normalised linear interpolation, still a unit quaternion
    q = slerp(identity, _about_z(1e-3), 0.5)
    assert abs(np.linalg.norm(q) - 1.0) < 1e-15
    np.testing.assert_allclose(q, _about_z(0.5e-3), atol=1e-12)


def test_rotation_vector_known_answers_and_the_torch_log_map():
    quarter_z = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(rotations.matrix_to_rotation_vector(quarter_z),
                               [0.0, 0.0, math.pi / 2], atol=1e-15)
    np.testing.assert_allclose(rotations.rotation_vector_to_matrix([0.0, 0.0, math.pi / 2]),
                               quarter_z, atol=1e-15)
    np.testing.assert_array_equal(rotations.matrix_to_rotation_vector(np.eye(3)), np.zeros(3))
    rng = np.random.default_rng(3)
    for vector in rng.normal(scale=0.8, size=(20, 3)):
        matrix = rotations.rotation_vector_to_matrix(vector)
        np.testing.assert_allclose(rotations.matrix_to_rotation_vector(matrix), vector,
                                   atol=1e-12)
        # the same map as core's differentiable one on tensors
        np.testing.assert_allclose(se3.so3_log(torch.from_numpy(matrix)).numpy(), vector,
                                   atol=1e-12)
    with pytest.raises(ValueError, match='3x3'):
        rotations.matrix_to_rotation_vector(np.eye(4))
    with pytest.raises(ValueError, match='3 values'):
        rotations.rotation_vector_to_matrix([1.0, 2.0])
