"""Filtering of the retargeted hand: One Euro filters on palm pose and fingers, dropouts, jump rejection.

One Euro filter (Casiez, Roussel, Vogel, CHI 2012): a first-order low-pass whose cutoff rises with
the signal's speed, ``cutoff = min_cutoff + beta * |speed|``: little jitter at rest, little lag in
fast moves. Positions are filtered as 3-vectors (speed in m/s), orientations on SO(3) (the filtered
quaternion moves towards the measurement by the filter's fraction of the relative rotation; speed in
rad/s), finger joints as an 11-vector (rad/s).

``TrackingFilter`` adds the tracking logic: a missing or rejected measurement holds the last output
for ``hold_s``, after which frames are marked untracked; a measurement that jumps more than
``max_jump_m`` from the last accepted one while tracking is rejected as a dropout; the first
measurement after an untracked span resets the filters, so the output starts where the hand is
instead of gliding there from where it was lost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from app.hand.retarget import ICUB_LOWER, ICUB_UPPER, Retargeted
from app.transforms import F64, quat_from_mat

__all__ = ["FilterConfig", "FilterOutput", "OneEuroConfig", "OneEuroQuat", "OneEuroVec", "TrackingFilter"]


@dataclass(frozen=True)
class OneEuroConfig:
    """One Euro parameters: min_cutoff_hz (Hz), beta (Hz per unit/s of speed), d_cutoff_hz (Hz)."""

    min_cutoff_hz: float = 1.5
    beta: float = 4.0
    d_cutoff_hz: float = 1.0

    def __post_init__(self) -> None:
        for name in ("min_cutoff_hz", "d_cutoff_hz"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"OneEuroConfig.{name} must be a positive number of Hz, got {v!r}")
        if not (isinstance(self.beta, int | float) and math.isfinite(self.beta) and self.beta >= 0):
            raise ValueError(f"OneEuroConfig.beta must be a number >= 0, got {self.beta!r}")


def _alpha(cutoff_hz: float, dt: float) -> float:
    tau = 1.0 / (2.0 * math.pi * cutoff_hz)
    return 1.0 / (1.0 + tau / dt)


class OneEuroVec:
    """One Euro filter of a vector signal; ``filter(t_s, x)`` returns the filtered vector (a new array)."""

    def __init__(self, cfg: OneEuroConfig) -> None:
        self.cfg = cfg
        self._x: F64 | None = None
        self._dx = 0.0
        self._t = 0.0

    def reset(self, t_s: float, x: F64) -> F64:
        """Start again at ``x`` (no history)."""
        self._x = np.array(x, dtype=np.float64)
        self._dx = 0.0
        self._t = t_s
        return self._x

    def filter(self, t_s: float, x: F64) -> F64:
        """Filter one sample taken at ``t_s`` (seconds, increasing)."""
        if self._x is None:
            return self.reset(t_s, x)
        if t_s <= self._t:
            return self._x
        dt = t_s - self._t
        d = x - self._x
        speed = math.sqrt(float(d @ d)) / dt
        self._dx += _alpha(self.cfg.d_cutoff_hz, dt) * (speed - self._dx)
        a = _alpha(self.cfg.min_cutoff_hz + self.cfg.beta * self._dx, dt)
        self._x = self._x + a * d  # a new array: returned ones are never changed later
        self._t = t_s
        return self._x


class OneEuroQuat:
    """One Euro filter of an orientation: unit wxyz quaternions in and out, speed in rad/s.

    The filtered quaternion moves towards the sample along the shortest arc by the filter's fraction
    (``q <- q * (q^-1 * sample)^alpha``). Plain floats: four numbers need no numpy.
    """

    def __init__(self, cfg: OneEuroConfig) -> None:
        self.cfg = cfg
        self._q: tuple[float, float, float, float] | None = None
        self._dw = 0.0
        self._t = 0.0

    def reset(self, t_s: float, q: F64) -> F64:
        """Start again at ``q`` (no history)."""
        w, x, y, z = (float(v) for v in q)
        n = math.sqrt(w * w + x * x + y * y + z * z)
        if w < 0.0:
            n = -n
        self._q = (w / n, x / n, y / n, z / n)
        self._dw = 0.0
        self._t = t_s
        return np.array(self._q)

    def filter(self, t_s: float, q: F64) -> F64:
        """Filter one orientation sample taken at ``t_s`` (seconds, increasing)."""
        if self._q is None:
            return self.reset(t_s, q)
        if t_s <= self._t:
            return np.array(self._q)
        dt = t_s - self._t
        aw, ax, ay, az = self._q
        bw, bx, by, bz = (float(v) for v in q)
        # r = conj(a) * b: the rotation from the filtered state to the sample, in the body frame.
        rw = aw * bw + ax * bx + ay * by + az * bz
        rx = aw * bx - ax * bw - ay * bz + az * by
        ry = aw * by + ax * bz - ay * bw - az * bx
        rz = aw * bz - ax * by + ay * bx - az * bw
        if rw < 0.0:  # same rotation, shorter way round
            rw, rx, ry, rz = -rw, -rx, -ry, -rz
        s = math.sqrt(rx * rx + ry * ry + rz * rz)
        angle = 2.0 * math.atan2(s, rw)
        self._dw += _alpha(self.cfg.d_cutoff_hz, dt) * (angle / dt - self._dw)
        a = _alpha(self.cfg.min_cutoff_hz + self.cfg.beta * self._dw, dt)
        if s > 1e-12:
            half = 0.5 * a * angle
            k = math.sin(half) / s
            cw, cx, cy, cz = math.cos(half), rx * k, ry * k, rz * k
            # a * c
            qw = aw * cw - ax * cx - ay * cy - az * cz
            qx = aw * cx + ax * cw + ay * cz - az * cy
            qy = aw * cy - ax * cz + ay * cw + az * cx
            qz = aw * cz + ax * cy - ay * cx + az * cw
            n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            if qw < 0.0:
                n = -n
            self._q = (qw / n, qx / n, qy / n, qz / n)
        self._t = t_s
        return np.array(self._q)


@dataclass(frozen=True)
class FilterConfig:
    """Tracking filter settings.

    position: One Euro on the palm position (beta in Hz per m/s).
    orientation: One Euro on the palm orientation (beta in Hz per rad/s).
    fingers: One Euro on the finger joints (beta in Hz per rad/s).
    hold_s: a dropout shorter than this holds the last pose (still tracked); longer ones are untracked.
    max_jump_m: while tracking, a palm displacement larger than this between accepted measurements is
        an implausible jump (0.3 m at 50 Hz is 15 m/s) and is treated as a dropout.
    enabled: False passes measurements through unfiltered (the dropout logic still applies).
    """

    position: OneEuroConfig = field(default_factory=lambda: OneEuroConfig(1.5, 4.0, 1.0))
    orientation: OneEuroConfig = field(default_factory=lambda: OneEuroConfig(1.5, 0.5, 1.0))
    fingers: OneEuroConfig = field(default_factory=lambda: OneEuroConfig(2.0, 0.5, 1.0))
    hold_s: float = 0.15
    max_jump_m: float = 0.3
    enabled: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.hold_s) and self.hold_s >= 0):
            raise ValueError(f"FilterConfig.hold_s must be >= 0 s, got {self.hold_s!r}")
        if not (math.isfinite(self.max_jump_m) and self.max_jump_m > 0):
            raise ValueError(f"FilterConfig.max_jump_m must be > 0 m, got {self.max_jump_m!r}")


@dataclass(frozen=True, slots=True)
class FilterOutput:
    """One filtered sample. status: "tracked", "held" (dropout within hold_s), "lost", "reset"."""

    tracked: bool
    p_world_palm: F64
    q_world_palm: F64
    fingers: F64
    grab: float
    pinch: float
    keypoints_world: F64 | None
    status: str


class TrackingFilter:
    """Stateful filter of retargeted measurements; ``update`` once per device frame, times increasing."""

    def __init__(self, cfg: FilterConfig, p_default: F64, q_default: F64) -> None:
        self.cfg = cfg
        self._pos = OneEuroVec(cfg.position)
        self._rot = OneEuroQuat(cfg.orientation)
        self._fing = OneEuroVec(cfg.fingers)
        self._p_default = np.asarray(p_default, dtype=np.float64)
        self._q_default = np.asarray(q_default, dtype=np.float64)
        self.reset()

    def reset(self) -> None:
        """Forget everything: the next measurement starts a new track."""
        self._tracking = False
        self._last_t: float | None = None
        self._raw_p: F64 | None = None
        self._out = FilterOutput(
            False, self._p_default, self._q_default, np.zeros(len(ICUB_LOWER)), 0.0, 0.0, None, "lost"
        )

    @property
    def tracking(self) -> bool:
        """True while the filter follows a hand (including held dropouts)."""
        return self._tracking

    def update(self, t_s: float, m: Retargeted | None) -> FilterOutput:
        """Filter one frame: ``m`` is the retargeted measurement, or None for a dropout."""
        jumped = (
            m is not None
            and self._tracking
            and self._raw_p is not None
            and float(np.sum((m.p_world_palm - self._raw_p) ** 2)) > self.cfg.max_jump_m**2
        )
        if jumped:
            m = None  # implausible jump: a tracking glitch, not a hand
        if m is None:
            held = self._tracking and self._last_t is not None and t_s - self._last_t <= self.cfg.hold_s
            if not held:
                self._tracking = False
            o = self._out
            self._out = FilterOutput(
                held,
                o.p_world_palm,
                o.q_world_palm,
                o.fingers,
                o.grab,
                o.pinch,
                o.keypoints_world,
                "held" if held else "lost",
            )
            return self._out
        status = "tracked"
        q_m = quat_from_mat(m.R_world_palm)
        if not self._tracking or not self.cfg.enabled:
            p = self._pos.reset(t_s, m.p_world_palm)
            q_palm = self._rot.reset(t_s, q_m)
            fingers = self._fing.reset(t_s, m.fingers)
            status = "reset" if not self._tracking else status
        else:
            p = self._pos.filter(t_s, m.p_world_palm)
            q_palm = self._rot.filter(t_s, q_m)
            fingers = np.clip(self._fing.filter(t_s, m.fingers), ICUB_LOWER, ICUB_UPPER)
        self._tracking = True
        self._last_t = t_s
        self._raw_p = m.p_world_palm
        self._out = FilterOutput(True, p, q_palm, fingers, m.grab, m.pinch, m.keypoints_world, status)
        return self._out
