"""Approach and retraction: a straight-line, speed-limited trajectory tracked by a PD body wrench.

The trajectory has a smooth-step (C1) profile in a normalised coordinate shared by position and
attitude, so both arrive together within ``v_max``/``a_max`` (m/s, m/s^2) and ``w_max`` (rad/s).
The PD acts in the world frame and is returned as a body-frame wrench (N, N m) for the thrusters.
"""

from __future__ import annotations

import math

import numpy as np

from app.control.model import RobotState
from app.handover import _kernels
from app.handover.config import MotionLimits
from app.transforms import F64, mat_from_quat, quat_conj, quat_mul


def _rotvec(q: F64) -> F64:
    """Rotation vector (rad) of a wxyz quaternion."""
    w = float(np.clip(q[0], -1.0, 1.0))
    if w < 0:
        q, w = -q, -w
    s = math.sqrt(max(0.0, 1.0 - w * w))
    ang = 2.0 * math.atan2(s, w)
    return np.zeros(3) if s < 1e-12 else q[1:4] / s * ang


def _duration(d: float, v: float, a: float) -> float:
    """Duration (s) of a smooth-step move over distance d whose peak speed (1.5 d/T) stays within v
    and whose peak acceleration (6 d/T^2) stays within a."""
    if d <= 0:
        return 0.0
    return max(1.5 * d / v, math.sqrt(6.0 * d / a))


class PoseMotion:
    """Plan from the current pose to a target at time t0; ``wrench`` tracks it."""

    def __init__(self, limits: MotionLimits) -> None:
        self.lim = limits
        self.p0 = np.zeros(3)
        self.p1 = np.zeros(3)
        self.q0 = np.array([1.0, 0, 0, 0])
        self.dq = np.zeros(3)  # rotation vector from q0 to q1 (world frame)
        self.t0 = 0.0
        self.T = 0.0
        self.q1 = self.q0.copy()
        self.ang = 0.0
        self.axis = np.array([1.0, 0.0, 0.0])
        self.dp = np.zeros(3)
        self._out = np.zeros(6)

    def plan(self, s: RobotState, p1: F64, q1: F64, t0: float) -> None:
        """Start a move from the state's pose to (p1, q1 wxyz) at time t0 (s)."""
        self.p0 = s.p_world_base.copy()
        self.q0 = s.q_world_base.copy()
        self.p1 = np.asarray(p1, dtype=float).copy()
        self.q1 = np.asarray(q1, dtype=float).copy()
        self.dq = _rotvec(quat_mul(self.q1, quat_conj(self.q0)))
        d = float(np.linalg.norm(self.p1 - self.p0))
        ang = float(np.linalg.norm(self.dq))
        self.ang = ang
        self.axis = self.dq / ang if ang > 1e-12 else np.array([1.0, 0.0, 0.0])
        self.dp = self.p1 - self.p0
        self.t0 = t0
        self.T = max(
            _duration(d, self.lim.v_max, self.lim.a_max), _duration(ang, self.lim.w_max, self.lim.w_max)
        )

    def _profile(self, t: float) -> tuple[float, float]:
        """Normalised progress u in [0, 1] and its rate (1/s) at time t."""
        if self.T <= 0.0:
            return 1.0, 0.0
        tau = min(max((t - self.t0) / self.T, 0.0), 1.0)
        # smooth-step (C1) profile: peak rate 1.5 / T, within the limits used to size T
        return tau * tau * (3.0 - 2.0 * tau), 6.0 * tau * (1.0 - tau) / self.T

    def reference(self, t: float) -> tuple[F64, F64, F64, F64]:
        """Reference position, wxyz, linear and angular velocity (world) at time t."""
        u, du = self._profile(t)
        p = self.p0 + u * (self.p1 - self.p0)
        v = du * (self.p1 - self.p0)
        ang = float(np.linalg.norm(self.dq))
        if ang > 1e-12:
            axis = self.dq / ang
            half = 0.5 * u * ang
            dqu = np.concatenate([[math.cos(half)], math.sin(half) * axis])
            q = quat_mul(dqu, self.q0)
        else:
            q = self.q0
        return p, q, v, du * self.dq

    def wrench(self, s: RobotState, t: float) -> tuple[F64, bool]:
        """Body-frame wrench (6,) tracking the reference, and whether the target is reached (compiled)."""
        lim = self.lim
        u, du = self._profile(t)
        out = np.empty(6)
        pos_err, rot_err, speed = _kernels.pd_wrench(
            s.qpos, s.qvel, self.p0, self.dp, self.q0, self.axis, self.ang, u, du,
            lim.kp_lin, lim.kd_lin, lim.kp_rot, lim.kd_rot, self.p1, self.q1, out,
        )  # fmt: skip
        arrived = (
            t >= self.t0 + self.T
            and pos_err < lim.arrive_pos_m
            and rot_err < lim.arrive_rot_rad
            and speed < lim.arrive_speed_mps
        )
        return out, arrived

    def wrench_reference(self, s: RobotState, t: float) -> tuple[F64, bool]:
        """The same as ``wrench`` in plain numpy (for tests and reading)."""
        lim = self.lim
        p_ref, q_ref, v_ref, w_ref = self.reference(t)
        R = mat_from_quat(s.q_world_base)
        w_world = R @ s.w_body_base
        f = lim.kp_lin * (p_ref - s.p_world_base) + lim.kd_lin * (v_ref - s.v_world_base)
        e_rot = _rotvec(quat_mul(q_ref, quat_conj(s.q_world_base)))
        tq = lim.kp_rot * e_rot + lim.kd_rot * (w_ref - w_world)
        out = np.concatenate([R.T @ f, R.T @ tq])
        pos_err = float(np.linalg.norm(self.p1 - s.p_world_base))
        rot_err = float(np.linalg.norm(_rotvec(quat_mul(self.q1, quat_conj(s.q_world_base)))))
        arrived = (
            t >= self.t0 + self.T
            and pos_err < lim.arrive_pos_m
            and rot_err < lim.arrive_rot_rad
            and float(np.linalg.norm(s.v_world_base)) < lim.arrive_speed_mps
        )
        return out, arrived
