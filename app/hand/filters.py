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

``GrabHold`` steadies a camera hand's grab: a monocular tracker reads a hand's depth from its shape,
so a hand closing (or opening) in place seems to move several cm (the calibration takes the shift
back where it was measured, not everywhere); while the fingers curl or open fast the palm pose stays
where it was when that began, and afterwards the difference fades slowly, slower than the robot's
release threshold alpha (the "pinch stabilisation" of VR hand tracking).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from app.hand.retarget import ICUB_LOWER, ICUB_UPPER, Retargeted
from app.transforms import F64, quat_conj, quat_from_mat, quat_mul

__all__ = [
    "FilterConfig",
    "FilterOutput",
    "GrabHold",
    "GrabHoldConfig",
    "OneEuroConfig",
    "OneEuroQuat",
    "OneEuroVec",
    "TrackingFilter",
]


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


@dataclass(frozen=True)
class GrabHoldConfig:
    """Grab steadying (module docstring; camera input).

    rate_rad_s: the fingers' curl (the mean flexion of the index, middle and little fingers' joints)
        changing faster than this (rad/s) holds the palm pose where it was (0: off).
    settle_s: the hold ends once the curl has changed slower than that for this long (s), or
        ``max_s`` after it began.
    return_mps, return_rad_s: the speeds (m/s, rad/s; world) at which the held pose's offset from the
        measured one fades after the hold.
    """

    rate_rad_s: float = 0.0
    settle_s: float = 0.15
    max_s: float = 0.8
    return_mps: float = 0.03
    return_rad_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("rate_rad_s", "settle_s", "max_s", "return_mps", "return_rad_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"GrabHoldConfig.{name} must be a number >= 0, got {v!r}")
        if self.return_mps <= 0 or self.return_rad_s <= 0:
            raise ValueError("GrabHoldConfig.return_mps and return_rad_s must be > 0")


#: The iCub joints whose mean is the curl (index, middle and little fingers' flexion; ``ICUB_JOINTS``).
_CURL_JOINTS = slice(5, 11)


def _shrink(q: F64, by_rad: float) -> F64:
    """The rotation ``q`` (wxyz) with its angle reduced by ``by_rad`` (not below 0)."""
    w = min(1.0, abs(float(q[0])))
    angle = 2.0 * math.acos(w)
    if angle <= by_rad or angle < 1e-9:
        return np.array([1.0, 0.0, 0.0, 0.0])
    axis = (q[1:] if q[0] >= 0 else -q[1:]) / math.sin(angle / 2.0)
    half = (angle - by_rad) / 2.0
    return np.concatenate([[math.cos(half)], math.sin(half) * axis])


class GrabHold:
    """Stateful grab steadying of filtered palm poses (m, wxyz; world); ``update`` once per frame."""

    def __init__(self, cfg: GrabHoldConfig) -> None:
        self.cfg = cfg
        self.reset()

    def reset(self) -> None:
        self._t: float | None = None
        self._curl = 0.0
        self._out: tuple[F64, F64] | None = None
        self._anchor: tuple[F64, F64] | None = None
        self._since = 0.0
        self._calm_since: float | None = None
        self._dp = np.zeros(3)
        self._dq = np.array([1.0, 0.0, 0.0, 0.0])  # shown = dq * measured

    @property
    def holding(self) -> bool:
        """True while the palm is held (the fingers are curling or opening)."""
        return self._anchor is not None

    def update(self, t_s: float, tracked: bool, fingers: F64, p_world: F64, q_world: F64) -> tuple[F64, F64]:
        """The palm pose to show for a measured one (m, wxyz; world) and its iCub finger joints (rad)."""
        cfg = self.cfg
        if cfg.rate_rad_s <= 0.0 or not tracked:
            self.reset()
            return p_world, q_world
        curl = float(np.mean(fingers[_CURL_JOINTS]))
        if self._t is None or self._out is None:
            self._t, self._curl, self._out = t_s, curl, (p_world, q_world)
            return self._out
        dt = t_s - self._t
        if dt <= 0.0:
            return self._out
        fast = abs(curl - self._curl) / dt > cfg.rate_rad_s
        self._t, self._curl = t_s, curl
        if self._anchor is None and fast:
            self._anchor, self._since, self._calm_since = self._out, t_s, None
        if self._anchor is not None:
            if fast:
                self._calm_since = None
            elif self._calm_since is None:
                self._calm_since = t_s
            done = t_s - self._since >= cfg.max_s or (
                self._calm_since is not None and t_s - self._calm_since >= cfg.settle_s
            )
            if not done:
                self._out = self._anchor
                return self._out
            p_a, q_a = self._anchor
            self._dp = p_a - p_world
            self._dq = quat_mul(q_a, quat_conj(q_world))
            self._anchor = None
        n = float(np.linalg.norm(self._dp))
        if n > 0.0:
            self._dp = self._dp * (max(0.0, n - cfg.return_mps * dt) / n)
        self._dq = _shrink(self._dq, cfg.return_rad_s * dt)
        if not self._dp.any() and self._dq[0] == 1.0:
            self._out = (p_world, q_world)  # nothing held back: the measured pose itself
            return self._out
        q = quat_mul(self._dq, q_world)
        self._out = (p_world + self._dp, q / np.linalg.norm(q))
        return self._out
