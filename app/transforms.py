"""Every rotation convention of the project, in one place.

Conventions (see DESIGN.md):
- quaternions are ``wxyz`` (MuJoCo, viser) everywhere except at the Pinocchio boundary (``xyzw``);
- roll-pitch-yaw ``rpy = [roll, pitch, yaw]`` is the paper's phi, with R = Rz(yaw) Ry(pitch) Rx(roll)
  (extrinsic x-y-z, the ZYX convention of the aerospace literature);
- ``N(rpy)`` maps Euler-angle rates to the angular velocity in the *inertial* frame:
  omega_world = N(rpy) @ rpy_dot (paper eq. 2); Q = R^T N maps them to the body frame (eq. 3).

Everything is in radians. Functions take and return numpy arrays of float64.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

F64 = NDArray[np.float64]

__all__ = [
    "F64",
    "euler_rate_map",
    "euler_rate_map_dot",
    "euler_rate_map_inv",
    "mat_from_quat",
    "mat_from_rpy",
    "quat_conj",
    "quat_from_axis_angle",
    "quat_from_mat",
    "quat_from_rpy",
    "quat_mul",
    "quat_rotate",
    "rpy_from_mat",
    "rpy_from_quat",
    "skew",
    "wrap_angle",
    "wxyz_to_xyzw",
    "xyzw_to_wxyz",
]


def wxyz_to_xyzw(q: ArrayLike) -> F64:
    """Reorder a quaternion from MuJoCo/viser order to Pinocchio/Eigen order."""
    w, x, y, z = np.asarray(q, dtype=np.float64)
    return np.array([x, y, z, w])


def xyzw_to_wxyz(q: ArrayLike) -> F64:
    """Reorder a quaternion from Pinocchio/Eigen order to MuJoCo/viser order."""
    x, y, z, w = np.asarray(q, dtype=np.float64)
    return np.array([w, x, y, z])


def skew(v: ArrayLike) -> F64:
    """The cross-product matrix [v]x, so that skew(a) @ b == cross(a, b)."""
    x, y, z = np.asarray(v, dtype=np.float64)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def quat_mul(a: ArrayLike, b: ArrayLike) -> F64:
    """Hamilton product a * b of two wxyz quaternions (apply b first, then a)."""
    aw, ax, ay, az = np.asarray(a, dtype=np.float64)
    bw, bx, by, bz = np.asarray(b, dtype=np.float64)
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_conj(q: ArrayLike) -> F64:
    """Conjugate (the inverse, for a unit quaternion) of a wxyz quaternion."""
    w, x, y, z = np.asarray(q, dtype=np.float64)
    return np.array([w, -x, -y, -z])


def quat_from_axis_angle(axis: ArrayLike, angle: float) -> F64:
    """Unit wxyz quaternion rotating by ``angle`` (rad) about ``axis`` (normalised here)."""
    a = np.asarray(axis, dtype=np.float64)
    n = float(np.linalg.norm(a))
    if n == 0.0:
        raise ValueError("rotation axis has zero length")
    s = math.sin(0.5 * angle) / n
    return np.array([math.cos(0.5 * angle), a[0] * s, a[1] * s, a[2] * s])


def mat_from_quat(q: ArrayLike) -> F64:
    """Rotation matrix of a wxyz quaternion (normalised here)."""
    w, x, y, z = np.asarray(q, dtype=np.float64)
    n = w * w + x * x + y * y + z * z
    if n == 0.0:
        raise ValueError("quaternion has zero norm")
    s = 2.0 / n
    return np.array(
        [
            [1.0 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y)],
            [s * (x * y + w * z), 1.0 - s * (x * x + z * z), s * (y * z - w * x)],
            [s * (x * z - w * y), s * (y * z + w * x), 1.0 - s * (x * x + y * y)],
        ]
    )


def quat_from_mat(R: ArrayLike) -> F64:
    """wxyz quaternion (w >= 0) of a rotation matrix (Shepperd's method, stable everywhere)."""
    m = np.asarray(R, dtype=np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s])
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return -q if q[0] < 0.0 else q


def quat_rotate(q: ArrayLike, v: ArrayLike) -> F64:
    """Rotate vector ``v`` by the wxyz quaternion ``q`` (returns R(q) @ v)."""
    return mat_from_quat(q) @ np.asarray(v, dtype=np.float64)


def mat_from_rpy(rpy: ArrayLike) -> F64:
    """R = Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
    r, p, y = (float(a) for a in np.asarray(rpy, dtype=np.float64))
    cr, sr = math.cos(r), math.sin(r)
    cp, sp = math.cos(p), math.sin(p)
    cy, sy = math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def rpy_from_mat(R: ArrayLike) -> F64:
    """Roll-pitch-yaw of a rotation matrix, pitch in [-pi/2, pi/2] (singular at +-pi/2)."""
    m = np.asarray(R, dtype=np.float64)
    pitch = math.asin(max(-1.0, min(1.0, -m[2, 0])))
    roll = math.atan2(m[2, 1], m[2, 2])
    yaw = math.atan2(m[1, 0], m[0, 0])
    return np.array([roll, pitch, yaw])


def quat_from_rpy(rpy: ArrayLike) -> F64:
    """wxyz quaternion of roll-pitch-yaw angles."""
    return quat_from_mat(mat_from_rpy(rpy))


def rpy_from_quat(q: ArrayLike) -> F64:
    """Roll-pitch-yaw of a wxyz quaternion."""
    return rpy_from_mat(mat_from_quat(q))


def euler_rate_map(rpy: ArrayLike) -> F64:
    """N(rpy): omega_world = N @ rpy_dot for R = Rz(yaw) Ry(pitch) Rx(roll) (paper eq. 2)."""
    _, p, y = (float(a) for a in np.asarray(rpy, dtype=np.float64))
    cp, sp = math.cos(p), math.sin(p)
    cy, sy = math.cos(y), math.sin(y)
    return np.array([[cy * cp, -sy, 0.0], [sy * cp, cy, 0.0], [-sp, 0.0, 1.0]])


def euler_rate_map_inv(rpy: ArrayLike) -> F64:
    """N(rpy)^-1: rpy_dot = N^-1 @ omega_world. Raises near the pitch singularity (|pitch| = pi/2)."""
    _, p, y = (float(a) for a in np.asarray(rpy, dtype=np.float64))
    cp, sp = math.cos(p), math.sin(p)
    if abs(cp) < 1e-9:
        raise ValueError(f"roll-pitch-yaw rate map is singular at pitch={p:.6f} rad")
    cy, sy = math.cos(y), math.sin(y)
    return np.array([[cy / cp, sy / cp, 0.0], [-sy, cy, 0.0], [cy * sp / cp, sy * sp / cp, 1.0]])


def euler_rate_map_dot(rpy: ArrayLike, rpy_dot: ArrayLike) -> F64:
    """Time derivative of N(rpy) along rpy_dot (rad/s)."""
    _, p, y = (float(a) for a in np.asarray(rpy, dtype=np.float64))
    _, dp, dy = (float(a) for a in np.asarray(rpy_dot, dtype=np.float64))
    cp, sp = math.cos(p), math.sin(p)
    cy, sy = math.cos(y), math.sin(y)
    return np.array(
        [
            [-sy * dy * cp - cy * sp * dp, -cy * dy, 0.0],
            [cy * dy * cp - sy * sp * dp, -sy * dy, 0.0],
            [-cp * dp, 0.0, 0.0],
        ]
    )


def wrap_angle(a: ArrayLike) -> F64:
    """Wrap angles (rad) to [-pi, pi)."""
    return (np.asarray(a, dtype=np.float64) + math.pi) % (2.0 * math.pi) - math.pi
