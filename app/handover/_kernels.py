"""Compiled (numba) per-step arithmetic of the round: the pose controller's wrench and the observation.

Both run every control step; in plain numpy each costs ~100 us of dispatch on 3-vectors, more than the
MuJoCo steps they sit between. The readable versions are ``PoseMotion.wrench_reference`` and the
formulas in the docstrings; tests hold them equal.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from app.transforms import F64


@njit(cache=True)
def _quat_mul(a: F64, b: F64, out: F64) -> None:  # pragma: no cover - compiled
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    out[0] = aw * bw - ax * bx - ay * by - az * bz
    out[1] = aw * bx + ax * bw + ay * bz - az * by
    out[2] = aw * by - ax * bz + ay * bw + az * bx
    out[3] = aw * bz + ax * by - ay * bx + az * bw


@njit(cache=True)
def _rotvec_between(q_to: F64, q_from: F64, out: F64) -> float:  # pragma: no cover - compiled
    """Rotation vector (world) of q_to * conj(q_from); returns its angle (rad)."""
    c = np.empty(4)
    c[0], c[1], c[2], c[3] = q_from[0], -q_from[1], -q_from[2], -q_from[3]
    e = np.empty(4)
    _quat_mul(q_to, c, e)
    if e[0] < 0.0:
        e[0], e[1], e[2], e[3] = -e[0], -e[1], -e[2], -e[3]
    w = min(1.0, e[0])
    s = math.sqrt(max(0.0, 1.0 - w * w))
    ang = 2.0 * math.atan2(s, w)
    if s < 1e-12:
        out[0] = out[1] = out[2] = 0.0
        return 0.0
    k = ang / s
    out[0], out[1], out[2] = e[1] * k, e[2] * k, e[3] * k
    return ang


@njit(cache=True)
def pd_wrench(
    qpos: F64,
    qvel: F64,
    p0: F64,
    dp: F64,
    q0: F64,
    axis: F64,
    ang: float,
    u: float,
    du: float,
    kp_l: float,
    kd_l: float,
    kp_r: float,
    kd_r: float,
    p1: F64,
    q1: F64,
    out: F64,
) -> tuple[float, float, float]:  # pragma: no cover - compiled
    """Body wrench (out, 6) tracking p = p0 + u dp, q = Rot(axis, u ang) q0; returns the distance (m)
    and angle (rad) to the final pose (p1, q1) and the base speed (m/s). qpos/qvel: MuJoCo layout."""
    qb = qpos[3:7]
    w, x, y, z = qb[0], qb[1], qb[2], qb[3]
    n = w * w + x * x + y * y + z * z
    s = 2.0 / n
    R = np.empty((3, 3))
    R[0, 0], R[0, 1], R[0, 2] = 1.0 - s * (y * y + z * z), s * (x * y - w * z), s * (x * z + w * y)
    R[1, 0], R[1, 1], R[1, 2] = s * (x * y + w * z), 1.0 - s * (x * x + z * z), s * (y * z - w * x)
    R[2, 0], R[2, 1], R[2, 2] = s * (x * z - w * y), s * (y * z + w * x), 1.0 - s * (x * x + y * y)
    half = 0.5 * u * ang
    dq = np.empty(4)
    sh = math.sin(half)
    dq[0], dq[1], dq[2], dq[3] = math.cos(half), sh * axis[0], sh * axis[1], sh * axis[2]
    q_ref = np.empty(4)
    _quat_mul(dq, q0, q_ref)
    e_rot = np.empty(3)
    _rotvec_between(q_ref, qb, e_rot)
    f = np.empty(3)
    tq = np.empty(3)
    for i in range(3):
        f[i] = kp_l * (p0[i] + u * dp[i] - qpos[i]) + kd_l * (du * dp[i] - qvel[i])
    # world angular velocity = R w_body
    for i in range(3):
        w_world = R[i, 0] * qvel[3] + R[i, 1] * qvel[4] + R[i, 2] * qvel[5]
        tq[i] = kp_r * e_rot[i] + kd_r * (du * ang * axis[i] - w_world)
    for j in range(3):
        out[j] = R[0, j] * f[0] + R[1, j] * f[1] + R[2, j] * f[2]
        out[3 + j] = R[0, j] * tq[0] + R[1, j] * tq[1] + R[2, j] * tq[2]
    dx, dy, dz = p1[0] - qpos[0], p1[1] - qpos[1], p1[2] - qpos[2]
    tmp = np.empty(3)
    rot_err = _rotvec_between(q1, qb, tmp)
    speed = math.sqrt(qvel[0] ** 2 + qvel[1] ** 2 + qvel[2] ** 2)
    return math.sqrt(dx * dx + dy * dy + dz * dz), rot_err, speed


@njit(cache=True)
def observe(
    site_p: F64, site_xmat: F64, vel6: F64, bar_qpos: F64, bar_qvel: F64
) -> tuple[float, float, float, float, float]:  # pragma: no cover - compiled
    """(gripper speed, push = -v . x_gripper, radial and axial distance of the grasp site from the bar's
    axis, bar speed). vel6: mj_objectVelocity of the site (world: angular, then linear)."""
    vx, vy, vz = vel6[3], vel6[4], vel6[5]
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    push = -(vx * site_xmat[0] + vy * site_xmat[3] + vz * site_xmat[6])
    w, x, y, z = bar_qpos[3], bar_qpos[4], bar_qpos[5], bar_qpos[6]
    n = w * w + x * x + y * y + z * z
    s = 2.0 / n
    ax, ay, az = s * (x * z + w * y), s * (y * z - w * x), 1.0 - s * (x * x + y * y)
    rx, ry, rz = site_p[0] - bar_qpos[0], site_p[1] - bar_qpos[1], site_p[2] - bar_qpos[2]
    along = rx * ax + ry * ay + rz * az
    px, py, pz = rx - along * ax, ry - along * ay, rz - along * az
    radial = math.sqrt(px * px + py * py + pz * pz)
    bs = math.sqrt(bar_qvel[0] ** 2 + bar_qvel[1] ** 2 + bar_qvel[2] ** 2)
    return speed, push, radial, along, bs
