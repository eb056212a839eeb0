"""Round trips and identities of every rotation convention in app/transforms.py."""

import numpy as np
import pytest

from app import transforms as tf

RNG = np.random.default_rng(7)


def random_quats(n: int) -> np.ndarray:
    q = RNG.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


@pytest.mark.parametrize("q", random_quats(50))
def test_quat_matrix_round_trip(q: np.ndarray) -> None:
    R = tf.mat_from_quat(q)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    q2 = tf.quat_from_mat(R)
    assert np.allclose(q2, q if q[0] >= 0 else -q, atol=1e-12)


def test_wxyz_xyzw_round_trip() -> None:
    q = np.array([0.1, 0.2, 0.3, 0.9])
    assert np.array_equal(tf.xyzw_to_wxyz(tf.wxyz_to_xyzw(q)), q)
    assert np.array_equal(tf.wxyz_to_xyzw(q), [0.2, 0.3, 0.9, 0.1])


@pytest.mark.parametrize("rpy", RNG.uniform([-3, -1.5, -3], [3, 1.5, 3], size=(50, 3)))
def test_rpy_round_trip_and_zyx_convention(rpy: np.ndarray) -> None:
    R = tf.mat_from_rpy(rpy)
    assert np.allclose(tf.rpy_from_mat(R), rpy, atol=1e-10)
    r, p, y = rpy
    Rz = tf.mat_from_quat(tf.quat_from_axis_angle([0, 0, 1], y))
    Ry = tf.mat_from_quat(tf.quat_from_axis_angle([0, 1, 0], p))
    Rx = tf.mat_from_quat(tf.quat_from_axis_angle([1, 0, 0], r))
    assert np.allclose(R, Rz @ Ry @ Rx, atol=1e-12)
    assert np.allclose(tf.rpy_from_quat(tf.quat_from_rpy(rpy)), rpy, atol=1e-10)


def test_quat_mul_matches_matrix_product() -> None:
    a, b = random_quats(2)
    assert np.allclose(tf.mat_from_quat(tf.quat_mul(a, b)), tf.mat_from_quat(a) @ tf.mat_from_quat(b))
    assert np.allclose(tf.quat_mul(a, tf.quat_conj(a)), [1, 0, 0, 0], atol=1e-12)
    v = RNG.normal(size=3)
    assert np.allclose(tf.quat_rotate(a, v), tf.mat_from_quat(a) @ v)


@pytest.mark.parametrize("seed", range(10))
def test_euler_rate_map_is_the_world_angular_velocity(seed: int) -> None:
    rng = np.random.default_rng(seed)
    rpy = rng.uniform([-3, -1.4, -3], [3, 1.4, 3])
    rpy_dot = rng.normal(size=3)
    h = 1e-6
    R0 = tf.mat_from_rpy(rpy - h * rpy_dot)
    R1 = tf.mat_from_rpy(rpy + h * rpy_dot)
    Rdot = (R1 - R0) / (2 * h)
    W = Rdot @ tf.mat_from_rpy(rpy).T  # [omega_world]x
    omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
    N = tf.euler_rate_map(rpy)
    assert np.allclose(N @ rpy_dot, omega, atol=1e-7)
    assert np.allclose(tf.euler_rate_map_inv(rpy) @ N, np.eye(3), atol=1e-12)
    Nd = (tf.euler_rate_map(rpy + h * rpy_dot) - tf.euler_rate_map(rpy - h * rpy_dot)) / (2 * h)
    assert np.allclose(tf.euler_rate_map_dot(rpy, rpy_dot), Nd, atol=1e-7)


def test_euler_rate_map_singularity_is_an_error() -> None:
    with pytest.raises(ValueError, match="singular"):
        tf.euler_rate_map_inv([0.0, np.pi / 2, 0.0])


def test_wrap_angle() -> None:
    assert np.allclose(tf.wrap_angle([np.pi + 0.1, -np.pi - 0.1, 0.3]), [-np.pi + 0.1, np.pi - 0.1, 0.3])


def test_zero_inputs_are_errors() -> None:
    with pytest.raises(ValueError):
        tf.quat_from_axis_angle([0, 0, 0], 1.0)
    with pytest.raises(ValueError):
        tf.mat_from_quat([0, 0, 0, 0])
