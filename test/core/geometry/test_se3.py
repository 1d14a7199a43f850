"""Known-answer and gradient tests of the SE(3) helpers."""

import math

import pytest
import torch

from tcsfm_ros.core.geometry import se3


def _random_twists(n, max_angle, dtype, seed=0):
    generator = torch.Generator().manual_seed(seed)
    t = torch.randn(n, 3, generator=generator, dtype=dtype)
    axis = torch.randn(n, 3, generator=generator, dtype=dtype)
    axis = axis / axis.norm(dim=-1, keepdim=True)
    angle = torch.rand(n, 1, generator=generator, dtype=dtype) * max_angle
    return torch.cat([t, axis * angle], dim=-1)


@pytest.mark.parametrize('dtype,tol', [(torch.float64, 1e-10), (torch.float32, 2e-5)])
@pytest.mark.parametrize('max_angle', [1e-9, 1e-5, 1e-3, 0.5, 3.0, math.pi - 1e-4])
def test_exp_log_roundtrip(dtype, tol, max_angle):
    xi = _random_twists(64, max_angle, dtype)
    transform = se3.exp(xi)
    assert torch.allclose(se3.log(transform), xi, atol=tol * 10, rtol=0)
    assert torch.allclose(se3.exp(se3.log(transform)), transform, atol=tol, rtol=0)
    rotation = transform[..., :3, :3]
    eye = torch.eye(3, dtype=dtype).expand_as(rotation)
    assert torch.allclose(rotation @ rotation.transpose(-1, -2), eye, atol=tol)
    assert torch.allclose(torch.linalg.det(rotation), torch.ones(64, dtype=dtype), atol=tol)


def test_exp_known_answers():
    # A pure rotation of 90 degrees about z maps x to y.
    xi = torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0, math.pi / 2], dtype=torch.float64)
    point = se3.transform_points(se3.exp(xi), torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64))
    assert torch.allclose(point, torch.tensor([[0.0, 1.0, 0.0]], dtype=torch.float64), atol=1e-12)
    # A screw motion: translate 1 along z while rotating pi about z ends at (0, 0, 1).
    xi = torch.tensor([0.0, 0.0, 1.0, 0.0, 0.0, math.pi], dtype=torch.float64)
    assert torch.allclose(se3.exp(xi)[:3, 3], torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64),
                          atol=1e-12)
    # Translation along x with a rotation about z follows the arc: V t = (sin a, 1 - cos a, 0)/a.
    a = 0.7
    xi = torch.tensor([1.0, 0.0, 0.0, 0.0, 0.0, a], dtype=torch.float64)
    expected = torch.tensor([math.sin(a) / a, (1 - math.cos(a)) / a, 0.0], dtype=torch.float64)
    assert torch.allclose(se3.exp(xi)[:3, 3], expected, atol=1e-12)


def test_log_at_pi_recovers_axis():
    for axis in torch.eye(3, dtype=torch.float64):
        xi = torch.cat([torch.zeros(3, dtype=torch.float64), axis * math.pi])
        omega = se3.log(se3.exp(xi))[3:]
        assert torch.allclose(omega.abs(), (axis * math.pi).abs(), atol=1e-7)


def test_compose_inverse():
    a_T_b = se3.exp(_random_twists(8, 2.0, torch.float64, seed=1))
    b_T_c = se3.exp(_random_twists(8, 2.0, torch.float64, seed=2))
    a_T_c = se3.compose(a_T_b, b_T_c)
    eye = se3.identity((8,), torch.float64)
    assert torch.allclose(se3.compose(a_T_b, se3.inverse(a_T_b)), eye, atol=1e-12)
    assert torch.allclose(se3.inverse(a_T_c), se3.compose(se3.inverse(b_T_c), se3.inverse(a_T_b)),
                          atol=1e-12)
    points_c = torch.randn(8, 5, 3, dtype=torch.float64)
    via_b = se3.transform_points(a_T_b, se3.transform_points(b_T_c, points_c))
    assert torch.allclose(se3.transform_points(a_T_c, points_c), via_b, atol=1e-12)
    # exp(-xi) is the inverse of exp(xi).
    xi = _random_twists(8, 2.0, torch.float64, seed=3)
    assert torch.allclose(se3.exp(-xi), se3.inverse(se3.exp(xi)), atol=1e-12)


def test_batch_shapes():
    xi = _random_twists(6, 1.0, torch.float32).reshape(2, 3, 6)
    assert se3.exp(xi).shape == (2, 3, 4, 4)
    assert se3.log(se3.exp(xi)).shape == (2, 3, 6)
    assert se3.euler_vec2mat(xi).shape == (2, 3, 4, 4)


@pytest.mark.parametrize('max_angle', [1e-6, 0.8])
def test_gradcheck(max_angle):
    xi = _random_twists(3, max_angle, torch.float64, seed=4).requires_grad_(True)
    assert torch.autograd.gradcheck(se3.exp, (xi,))
    transform = se3.exp(_random_twists(3, max_angle, torch.float64, seed=5)).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda t: se3.log(t), (transform,))
    assert torch.autograd.gradcheck(se3.euler_vec2mat, (xi,))


def test_exp_gradient_finite_at_zero():
    xi = torch.zeros(1, 6, dtype=torch.float64, requires_grad=True)
    se3.exp(xi).sum().backward()
    assert torch.isfinite(xi.grad).all()


def test_euler_convention_known_answer():
    # R = Rx(a) Ry(b) Rz(c), translation used directly.
    a, b, c = 0.1, -0.2, 0.3
    vec = torch.tensor([1.0, 2.0, 3.0, a, b, c], dtype=torch.float64)
    rx = torch.tensor([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]],
                      dtype=torch.float64)
    ry = torch.tensor([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]],
                      dtype=torch.float64)
    rz = torch.tensor([[math.cos(c), -math.sin(c), 0], [math.sin(c), math.cos(c), 0], [0, 0, 1]],
                      dtype=torch.float64)
    matrix = se3.euler_vec2mat(vec)
    assert torch.allclose(matrix[:3, :3], rx @ ry @ rz, atol=1e-15)
    assert torch.equal(matrix[:3, 3], vec[:3])
    assert torch.equal(matrix[3], torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64))
    # Not the SE(3) exponential: they differ at second order.
    assert (se3.exp(vec) - matrix).abs().max() > 1e-3


def test_euler_mat2vec_inverts_vec2mat():
    vec = torch.tensor([[0.3, -0.2, 1.0, 0.1, -0.4, 0.7], [0.0, 0.0, 0.0, -0.5, 0.2, -2.5]],
                       dtype=torch.float64)
    assert torch.allclose(se3.euler_mat2vec(se3.euler_vec2mat(vec)), vec, atol=1e-12)


def test_roll_pitch_yaw_known_answers_and_inverse():
    # R = Rz(yaw) Ry(pitch) Rx(roll): a quarter turn of each axis alone, then a mixed one.
    quarter = math.pi / 2
    assert torch.allclose(se3.rotation_from_rpy(quarter, 0.0, 0.0),
                          torch.tensor([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=torch.float64),
                          atol=1e-15)
    assert torch.allclose(se3.rotation_from_rpy(0.0, 0.0, quarter),
                          torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=torch.float64),
                          atol=1e-15)
    roll, pitch, yaw = 0.1, -0.2, 2.5
    rotation = se3.rotation_from_rpy(roll, pitch, yaw)
    rx, ry, rz = (se3.so3_exp(torch.tensor(v, dtype=torch.float64))
                  for v in ([roll, 0, 0], [0, pitch, 0], [0, 0, yaw]))
    assert torch.allclose(rotation, rz @ ry @ rx, atol=1e-15)
    # The inverse reads numpy and tensors alike, as plain floats.
    for matrix, tol in ((rotation, 1e-12), (rotation.numpy(), 1e-12), (rotation.float(), 1e-6)):
        angles = se3.rpy_from_rotation(matrix)
        assert all(type(angle) is float for angle in angles)
        assert angles == pytest.approx((roll, pitch, yaw), abs=tol)
    # Beyond |pitch| = pi/2 the angles are another triple of the same rotation.
    other = se3.rpy_from_rotation(se3.rotation_from_rpy(0.3, 2.0, -0.4))
    assert other[1] == pytest.approx(math.pi - 2.0, abs=1e-12)
    assert torch.allclose(se3.rotation_from_rpy(*other), se3.rotation_from_rpy(0.3, 2.0, -0.4),
                          atol=1e-12)
