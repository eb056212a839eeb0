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
from app.transforms import F64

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
    """One Euro filter of a vector signal; ``filter(t_s, x)`` returns the filtered vector."""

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
        return self._x.copy()

    def filter(self, t_s: float, x: F64) -> F64:
        """Filter one sample taken at ``t_s`` (seconds, increasing)."""
        if self._x is None or t_s <= self._t:
            return self.reset(t_s, x) if self._x is None else self._x.copy()
        dt = t_s - self._t
        speed = float(np.linalg.norm(x - self._x)) / dt
        a_d = _alpha(self.cfg.d_cutoff_hz, dt)
        self._dx += a_d * (speed - self._dx)
        a = _alpha(self.cfg.min_cutoff_hz + self.cfg.beta * self._dx, dt)
        self._x = self._x + a * (x - self._x)
        self._t = t_s
        return self._x.copy()


def _log_rot(R: F64) -> F64:
    """Rotation vector (axis * angle, rad) of a rotation matrix."""
    c = max(-1.0, min(1.0, 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)))
    angle = math.acos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-9:
        return 0.5 * w
    s = math.sin(angle)
    if s < 1e-6:  # near pi: axis from the diagonal
        axis = np.sqrt(np.maximum(0.0, (np.diag(R) + 1.0) / 2.0))
        axis *= np.where(w >= 0, 1.0, -1.0)
        n = float(np.linalg.norm(axis))
        return axis / n * angle if n > 0 else np.zeros(3)
    return w * (angle / (2.0 * s))


def _exp_rot(w: F64) -> F64:
    """Rotation matrix of a rotation vector (Rodrigues)."""
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        return np.eye(3)
    k = w / angle
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


class OneEuroQuat:
    """One Euro filter of an orientation (rotation matrices in, matrices out; speed in rad/s)."""

    def __init__(self, cfg: OneEuroConfig) -> None:
        self.cfg = cfg
        self._R: F64 | None = None
        self._dw = 0.0
        self._t = 0.0

    def reset(self, t_s: float, R: F64) -> F64:
        """Start again at ``R`` (no history)."""
        self._R = np.array(R, dtype=np.float64)
        self._dw = 0.0
        self._t = t_s
        return self._R.copy()

    def filter(self, t_s: float, R: F64) -> F64:
        """Filter one orientation sample taken at ``t_s`` (seconds, increasing)."""
        if self._R is None:
            return self.reset(t_s, R)
        if t_s <= self._t:
            return self._R.copy()
        dt = t_s - self._t
        w = _log_rot(self._R.T @ R)  # body-frame rotation from the filtered state to the sample
        speed = float(np.linalg.norm(w)) / dt
        self._dw += _alpha(self.cfg.d_cutoff_hz, dt) * (speed - self._dw)
        a = _alpha(self.cfg.min_cutoff_hz + self.cfg.beta * self._dw, dt)
        R_new = self._R @ _exp_rot(a * w)
        # Re-orthonormalise (cheap, keeps round-off from accumulating over long runs).
        u, _, vt = np.linalg.svd(R_new)
        self._R = u @ vt
        self._t = t_s
        return self._R.copy()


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
    R_world_palm: F64
    fingers: F64
    grab: float
    pinch: float
    keypoints_world: F64 | None
    status: str


class TrackingFilter:
    """Stateful filter of retargeted measurements; ``update`` once per device frame, times increasing."""

    def __init__(self, cfg: FilterConfig, p_default: F64, R_default: F64) -> None:
        self.cfg = cfg
        self._pos = OneEuroVec(cfg.position)
        self._rot = OneEuroQuat(cfg.orientation)
        self._fing = OneEuroVec(cfg.fingers)
        self._p_default = np.asarray(p_default, dtype=np.float64)
        self._R_default = np.asarray(R_default, dtype=np.float64)
        self.reset()

    def reset(self) -> None:
        """Forget everything: the next measurement starts a new track."""
        self._tracking = False
        self._last_t: float | None = None
        self._raw_p: F64 | None = None
        self._out = FilterOutput(
            False, self._p_default, self._R_default, np.zeros(len(ICUB_LOWER)), 0.0, 0.0, None, "lost"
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
            and float(np.linalg.norm(m.p_world_palm - self._raw_p)) > self.cfg.max_jump_m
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
                o.R_world_palm,
                o.fingers,
                o.grab,
                o.pinch,
                o.keypoints_world,
                "held" if held else "lost",
            )
            return self._out
        status = "tracked"
        if not self._tracking or not self.cfg.enabled:
            p = self._pos.reset(t_s, m.p_world_palm)
            R = self._rot.reset(t_s, m.R_world_palm)
            q = self._fing.reset(t_s, m.fingers)
            status = "reset" if not self._tracking else status
        else:
            p = self._pos.filter(t_s, m.p_world_palm)
            R = self._rot.filter(t_s, m.R_world_palm)
            q = np.clip(self._fing.filter(t_s, m.fingers), ICUB_LOWER, ICUB_UPPER)
        self._tracking = True
        self._last_t = t_s
        self._raw_p = m.p_world_palm
        self._out = FilterOutput(True, p, R, q, m.grab, m.pinch, m.keypoints_world, status)
        return self._out
