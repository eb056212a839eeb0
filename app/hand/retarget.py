"""Retargeting a tracked human hand (world frame) to the iCub hand: palm pose and 11 finger joints.

The iCub palm link frame (both hands): x along the fingers, z = minus the palm normal (fingers curl
towards -z), y = z x x; the thumb is at +y on the right hand and at -y on the left one. The knuckles
sit near x = 0..0.01 m, the wrist near x = -0.09 m. Joint angles are positive in flexion.

From 21 keypoints (MediaPipe order, see ``app.hand.observation``), per finger, in the palm frame
mirrored so the thumb is always at +y ("canonical right"):
- proximal (MCP) flexion: signed angle from the metacarpal (wrist -> MCP) to the proximal phalanx
  (MCP -> PIP) about the palm's lateral axis y, positive towards the palm (-z);
- distal: the iCub couples PIP and DIP in one joint that moves its last link, so it is the signed angle
  from the proximal phalanx to the chord PIP -> tip (where a two-link finger puts the fingertip);
- the iCub pinky joints drive ring and little finger together: by default they follow the mean of
  the human ring and pinky;
- index abduction: angle of the index proximal phalanx from the middle one in the palm plane,
  positive away from the middle finger (towards the thumb);
- thumb opposition (``metacarpus_joint``): the swing of the thumb (chord CMC -> tip) in the palm's
  y-z plane, from lateral (+y, in the palm plane) towards the palm side (-z) and across it:
  ``atan2(-c_z, c_y)``, then ``gain * (swing - rest)``. On the iCub the same measure runs 0.22..1.14
  over the joint's 0..1.40 rad, hence the default gain 1.4; human rest postures swing 0.2 (flat hand)
  to 0.85 (Leap's relaxed hand model), a pinch 1.4. The thumb's own rotation (``thumb_rotation_joint``)
  is not observable from keypoints and is coupled to opposition; thumb MCP and IP flexion are the
  unsigned bone angles.
Every joint is clipped to the iCub limits. Without keypoints (fingertips-only devices) the fingers
come from a synergy: a power-grasp posture scaled by the grab strength and a pinch posture by the
pinch strength, with both strengths estimated when the device does not report them.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from app.hand.frame import ICUB_JOINTS, N_FINGER_JOINTS, Side
from app.hand.observation import HandObservation
from app.transforms import F64, mat_from_quat

__all__ = [
    "ICUB_LOWER",
    "ICUB_UPPER",
    "MAX_FIST_SHIFT_M",
    "PINCH_POSTURE",
    "POWER_POSTURE",
    "RetargetConfig",
    "Retargeted",
    "palm_frame_from_keypoints",
    "palm_frame_from_normal",
    "retarget",
    "synergy_fingers",
]

# iCub limits (rad) in ICUB_JOINTS order, from left_hand_mk3/model.urdf (the right hand mirrors it).
ICUB_LIMITS: dict[str, tuple[float, float]] = {
    "metacarpus_joint": (0.0, 1.3962634015954636),
    "thumb_rotation_joint": (-1.2217304763960306, 0.0),
    "thumb_proximal_joint": (0.0, 1.4835298641951802),
    "thumb_distal_joint": (0.0, 0.9599310885968813),
    "index_adduction_joint": (0.0, 0.17453292519943295),
    "index_proximal_joint": (0.0, 1.6580627893946132),
    "index_distal_joint": (0.0, 1.837831702350029),
    "medium_proximal_joint": (0.0, 1.6580627893946132),
    "medium_distal_joint": (0.0, 1.837831702350029),
    "pinky_proximal_joint": (0.0, 1.6580627893946132),
    "pinky_distal_joint": (0.0, 1.837831702350029),
}
ICUB_LOWER: F64 = np.array([ICUB_LIMITS[j][0] for j in ICUB_JOINTS])
ICUB_UPPER: F64 = np.array([ICUB_LIMITS[j][1] for j in ICUB_JOINTS])

# Synergy postures (rad, ICUB_JOINTS order): a power grasp around a ~3 cm bar and a thumb-index pinch.
POWER_POSTURE: tuple[float, ...] = (1.2, -1.0, 0.9, 0.7, 0.0, 1.45, 1.6, 1.45, 1.6, 1.45, 1.6)
PINCH_POSTURE: tuple[float, ...] = (1.2, -0.9, 0.7, 0.5, 0.0, 0.9, 0.9, 0.0, 0.0, 0.0, 0.0)

_I_META, _I_ROT, _I_TPROX, _I_TDIST, _I_ABD = 0, 1, 2, 3, 4


#: The largest closing artefact a calibration may correct (m): more is a hand that moved between poses.
MAX_FIST_SHIFT_M = 0.4


@dataclass(frozen=True)
class RetargetConfig:
    """How a human hand becomes iCub palm pose and joints. Lengths in metres, angles in radians.

    knuckle_offset_palm: the iCub knuckle centroid in its palm link frame (right hand; y mirrored for
        the left): the palm origin is placed so that it sits on the human knuckle centroid.
    palm_to_knuckles_m: without keypoints, the human knuckle centroid is this far from the device's
        palm centre along the finger direction (0.019 m on Leap's hand model).
    orientation: "device" uses the device's palm normal and direction when it gives them (Leap),
        "keypoints" always builds the palm frame from wrist and knuckles when there are keypoints.
    pinky_from: which human finger(s) drive the iCub pinky joints.
    abduction_rest_rad, abduction_gain: index abduction = gain * (spread - rest), then clipped (human
        index-middle spread is ~0.05 rad closed, 0.2-0.3 open; the iCub joint has 0..0.17).
    opposition_rest_rad, opposition_gain: thumb opposition = gain * (swing - rest), then clipped.
    thumb_rotation_coupling: thumb_rotation_joint = -coupling * metacarpus_joint.
    power_posture, pinch_posture: synergy postures (11 joints) for fingertips-only frames.
    sphere_open_m, sphere_closed_m: Leap grasp-sphere radius of an open hand and of a fist, to
        estimate grab where the device gives no grabStrength.
    pinch_open_m, pinch_closed_m: thumb-index tip distance of no pinch and of a full pinch.
    grab_curl_open_rad, grab_curl_closed_rad: with keypoints, the grab ramps from 0 to 1 as the mean
        curl of the iCub finger joints (index, middle, pinky: the sum of their joints / 3, rad) goes
        from the first to the second (a participant's calibration sets them, ``app.hand.calibration``).
    palm_turn_wxyz: a fixed turn of the palm frame (unit wxyz quaternion, in the palm frame: the
        iCub palm's rotation is R_measured @ R(turn)), with the iCub knuckles kept on the human ones.
        Identity by default; a webcam calibration sets it so that the hand held up to the camera
        becomes the hand held out ready to take the bar (``app.hand.calibration``).
    finger_open_rad, finger_fist_rad: a participant's own open hand and fist, as iCub joints (11,
        ICUB_JOINTS order, rad), or None. Set (by a webcam calibration), each joint whose fist bends it
        ``FINGER_RANGE_MIN_RAD`` more than the open hand is mapped linearly from that range onto the
        iCub's, from its lower limit (straight) to the fist's angle: a relaxed open hand (whose
        fingers curl ~1 rad) opens the iCub hand flat, so that it can come around the bar without its
        fingertips pushing it. The grab still follows the unmapped curl.
    fist_shift_m, fist_curl_rad: a monocular camera's position artefact of closing the hand (world
        frame, m): where the fist held in place reads, less where the open hand did, and the mean curls
        (rad) of that open hand and fist. Set (by a webcam calibration), the palm is moved back by
        ``u * fist_shift_m``, u the curl's fraction from the open hand to the fist (clipped to 0..1):
        on the real video a hand closing in place read 23 cm farther from the camera, which would yank
        the simulated hand off the bar as the participant closes it.
    """

    knuckle_offset_palm: tuple[float, float, float] = (0.011, 0.0, 0.004)
    palm_to_knuckles_m: float = 0.019
    orientation: Literal["device", "keypoints"] = "device"
    pinky_from: Literal["pinky", "ring", "mean"] = "mean"
    abduction_rest_rad: float = 0.1
    abduction_gain: float = 1.0
    opposition_rest_rad: float = 0.3
    opposition_gain: float = 1.4
    thumb_rotation_coupling: float = 0.875
    power_posture: tuple[float, ...] = POWER_POSTURE
    pinch_posture: tuple[float, ...] = PINCH_POSTURE
    sphere_open_m: float = 0.11
    sphere_closed_m: float = 0.04
    pinch_open_m: float = 0.09
    pinch_closed_m: float = 0.02
    grab_curl_open_rad: float = 0.3
    grab_curl_closed_rad: float = 3.0
    palm_turn_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    finger_open_rad: tuple[float, ...] | None = None
    finger_fist_rad: tuple[float, ...] | None = None
    fist_shift_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    fist_curl_rad: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if self.orientation not in ("device", "keypoints"):
            raise ValueError(
                f"RetargetConfig.orientation must be 'device' or 'keypoints', got {self.orientation!r}"
            )
        if self.pinky_from not in ("pinky", "ring", "mean"):
            raise ValueError(f"RetargetConfig.pinky_from must be pinky/ring/mean, got {self.pinky_from!r}")
        if len(self.knuckle_offset_palm) != 3 or not all(math.isfinite(v) for v in self.knuckle_offset_palm):
            raise ValueError("RetargetConfig.knuckle_offset_palm must be 3 finite numbers (m)")
        lo, hi = self.grab_curl_open_rad, self.grab_curl_closed_rad
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(
                f"RetargetConfig.grab_curl_open_rad ({lo!r}) must be finite and below "
                f"grab_curl_closed_rad ({hi!r})"
            )
        for name in ("power_posture", "pinch_posture"):
            v = np.asarray(getattr(self, name), dtype=np.float64)
            if v.shape != (N_FINGER_JOINTS,):
                raise ValueError(f"RetargetConfig.{name} must have {N_FINGER_JOINTS} values, got {v.size}")
            if np.any(v < ICUB_LOWER - 1e-9) or np.any(v > ICUB_UPPER + 1e-9):
                raise ValueError(f"RetargetConfig.{name} is outside the iCub joint limits")
        for name in ("palm_to_knuckles_m", "abduction_gain", "opposition_gain", "thumb_rotation_coupling"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"RetargetConfig.{name} must be a finite number >= 0, got {v!r}")
        q = self.palm_turn_wxyz
        ok = len(q) == 4 and all(isinstance(v, int | float) and math.isfinite(v) for v in q)
        if not ok or abs(math.sqrt(sum(v * v for v in q)) - 1.0) > 1e-6:
            raise ValueError(f"RetargetConfig.palm_turn_wxyz must be a unit wxyz quaternion, got {q!r}")
        object.__setattr__(self, "palm_turn_wxyz", tuple(float(v) for v in q))  # hashable (a TOML list)
        ranges = (self.finger_open_rad, self.finger_fist_rad)
        if (ranges[0] is None) != (ranges[1] is None):
            raise ValueError("RetargetConfig.finger_open_rad and finger_fist_rad come together (or neither)")
        for name, angles in zip(("finger_open_rad", "finger_fist_rad"), ranges, strict=True):
            if angles is not None:
                if len(angles) != N_FINGER_JOINTS or not all(
                    isinstance(x, int | float) and math.isfinite(x) for x in angles
                ):
                    raise ValueError(f"RetargetConfig.{name} must be {N_FINGER_JOINTS} finite angles (rad)")
                object.__setattr__(self, name, tuple(float(x) for x in angles))
        if len(self.fist_shift_m) != 3 or not all(
            isinstance(v, int | float) and math.isfinite(v) and abs(v) <= MAX_FIST_SHIFT_M
            for v in self.fist_shift_m
        ):
            raise ValueError(
                f"RetargetConfig.fist_shift_m must be 3 finite numbers within {MAX_FIST_SHIFT_M} m, "
                f"got {self.fist_shift_m!r}"
            )
        object.__setattr__(self, "fist_shift_m", tuple(float(v) for v in self.fist_shift_m))
        fc = self.fist_curl_rad
        if fc is not None:
            if not (
                len(fc) == 2
                and all(isinstance(v, int | float) and math.isfinite(v) for v in fc)
                and fc[0] < fc[1]
            ):
                raise ValueError(
                    f"RetargetConfig.fist_curl_rad must be (open, fist) curls, open < fist, got {fc!r}"
                )
            object.__setattr__(self, "fist_curl_rad", (float(fc[0]), float(fc[1])))
        if not (0.0 < self.sphere_closed_m < self.sphere_open_m):
            raise ValueError("RetargetConfig needs 0 < sphere_closed_m < sphere_open_m")
        if not (0.0 < self.pinch_closed_m < self.pinch_open_m):
            raise ValueError("RetargetConfig needs 0 < pinch_closed_m < pinch_open_m")


@dataclass(frozen=True, slots=True)
class Retargeted:
    """The iCub targets for one observation, world frame.

    p_world_palm: (3,) palm link origin, metres. R_world_palm: (3, 3) palm link orientation.
    fingers: (11,) joint targets, rad, ICUB_JOINTS order, inside the iCub limits.
    grab, pinch: 0..1. keypoints_world: (21, 3) or None.
    """

    p_world_palm: F64
    R_world_palm: F64
    fingers: F64
    grab: float
    pinch: float
    keypoints_world: F64 | None


def _unit(v: Sequence[float]) -> tuple[float, float, float] | None:
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if not (n > 1e-9) or not math.isfinite(n):
        return None
    return (v[0] / n, v[1] / n, v[2] / n)


def _cross(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float]:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _reject(v: Sequence[float], u: Sequence[float]) -> tuple[float, float, float]:
    """v minus its component along the unit vector u."""
    d = v[0] * u[0] + v[1] * u[1] + v[2] * u[2]
    return (v[0] - d * u[0], v[1] - d * u[1], v[2] - d * u[2])


def _columns(x: Sequence[float], y: Sequence[float], z: Sequence[float]) -> F64:
    return np.array([[x[0], y[0], z[0]], [x[1], y[1], z[1]], [x[2], y[2], z[2]]])


def _frame(x: Sequence[float], y_hint: Sequence[float]) -> F64 | None:
    """Rotation with columns x, y, z = x cross y from a finger direction and a lateral hint."""
    xn = _unit(x)
    if xn is None:
        return None
    yn = _unit(_reject(y_hint, xn))
    if yn is None:
        return None
    return _columns(xn, yn, _cross(xn, yn))


def palm_frame_from_normal(normal: F64, direction: F64) -> F64 | None:
    """Palm rotation from a palm normal and a finger direction (any side): x = direction, z = -normal."""
    xn = _unit(direction.tolist())
    if xn is None:
        return None
    n = normal.tolist()
    zn = _unit(_reject((-n[0], -n[1], -n[2]), xn))
    if zn is None:
        return None
    return _columns(xn, _cross(zn, xn), zn)


def palm_frame_from_keypoints(kp: F64, side: Side) -> F64 | None:
    """Palm rotation from wrist and knuckles: x wrist -> middle MCP, y towards the thumb (right) or
    towards the pinky (left), so that z is minus the palm normal on both hands."""
    k = kp[[0, 5, 9, 17]].tolist()
    x = _sub(k[2], k[0])
    across = _sub(k[1], k[3])  # pinky knuckle -> index knuckle: towards the thumb
    if side != "right":
        across = (-across[0], -across[1], -across[2])
    return _frame(x, across)


def _flex(u: Sequence[float], v: Sequence[float]) -> float:
    """Signed angle from u to v about +y, positive when v bends towards -z (flexion)."""
    return math.atan2(u[2] * v[0] - u[0] * v[2], u[0] * v[0] + u[2] * v[2])


def _sub(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float]:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _angle(u: Sequence[float], v: Sequence[float]) -> float:
    nu = math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
    nv = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if nu < 1e-9 or nv < 1e-9:
        return 0.0
    c = (u[0] * v[0] + u[1] * v[1] + u[2] * v[2]) / (nu * nv)
    return math.acos(max(-1.0, min(1.0, c)))


def _ramp(x: float, zero_at: float, one_at: float) -> float:
    return min(1.0, max(0.0, (x - zero_at) / (one_at - zero_at)))


_LO = ICUB_LOWER.tolist()
_HI = ICUB_UPPER.tolist()


def fingers_from_keypoints(local: F64, cfg: RetargetConfig) -> F64:
    """iCub joints from keypoints in the canonical right palm frame (thumb at +y), clipped to limits.

    Plain floats on purpose: some 150 scalar operations cost less than 40 numpy calls on tiny arrays.
    """
    k = local.tolist()
    wrist = k[0]
    prox: list[float] = []
    dist: list[float] = []
    b1s: list[tuple[float, float, float]] = []
    for m in (5, 9, 13, 17):
        b0 = _sub(k[m], wrist)
        b1 = _sub(k[m + 1], k[m])
        prox.append(_flex(b0, b1))
        dist.append(_flex(b1, _sub(k[m + 3], k[m + 1])))
        b1s.append(b1)
    if cfg.pinky_from == "mean":
        pp, pd = 0.5 * (prox[2] + prox[3]), 0.5 * (dist[2] + dist[3])
    elif cfg.pinky_from == "ring":
        pp, pd = prox[2], dist[2]
    else:
        pp, pd = prox[3], dist[3]
    i1, m1 = b1s[0], b1s[1]
    spread = math.atan2(m1[0] * i1[1] - m1[1] * i1[0], m1[0] * i1[0] + m1[1] * i1[1])
    chord = _sub(k[4], k[1])
    swing = math.atan2(-chord[2], chord[1])
    meta = _sub(k[2], k[1])
    p1 = _sub(k[3], k[2])
    q = [
        cfg.opposition_gain * (swing - cfg.opposition_rest_rad),
        0.0,
        _angle(meta, p1),
        _angle(p1, _sub(k[4], k[3])),
        cfg.abduction_gain * (spread - cfg.abduction_rest_rad),
        prox[0],
        dist[0],
        prox[1],
        dist[1],
        pp,
        pd,
    ]
    q = [min(hi, max(lo, v)) for v, lo, hi in zip(q, _LO, _HI, strict=True)]
    q[_I_ROT] = max(_LO[_I_ROT], -cfg.thumb_rotation_coupling * q[_I_META])
    return np.array(q)


def synergy_fingers(grab: float, pinch: float, cfg: RetargetConfig) -> F64:
    """Fingers from grab and pinch strengths (0..1): the larger of the scaled power and pinch postures."""
    g = min(1.0, max(0.0, grab))
    p = min(1.0, max(0.0, pinch))
    power = g * np.asarray(cfg.power_posture)
    pinch_q = p * np.asarray(cfg.pinch_posture)
    # thumb_rotation is negative: take the larger magnitude there too.
    q = np.where(np.abs(pinch_q) > np.abs(power), pinch_q, power)
    return np.clip(q, ICUB_LOWER, ICUB_UPPER)


def _estimate_grab(obs: HandObservation, cfg: RetargetConfig) -> float:
    if obs.sphere_radius_m is not None:
        return _ramp(obs.sphere_radius_m, cfg.sphere_open_m, cfg.sphere_closed_m)
    # Leap reports only extended fingers: the fewer it sees, the more closed the hand.
    return 1.0 - min(5, obs.n_tips) / 5.0


def _estimate_pinch(tips: F64 | None, cfg: RetargetConfig) -> float:
    if tips is None or not (np.all(np.isfinite(tips[0])) and np.all(np.isfinite(tips[1]))):
        return 0.0
    v = tips[0] - tips[1]
    d = math.sqrt(float(v @ v))
    return _ramp(d, cfg.pinch_open_m, cfg.pinch_closed_m)


#: Least bend (rad) from a participant's open hand to their fist for a joint to be range-mapped.
FINGER_RANGE_MIN_RAD = 0.15


def _own_range(q: F64, q_open: tuple[float, ...], q_fist: tuple[float, ...]) -> F64:
    """Joints mapped from [open, fist] onto [iCub lower limit, fist] (see RetargetConfig), clipped."""
    o, c = np.asarray(q_open), np.asarray(q_fist)
    span = c - o
    mapped = ICUB_LOWER + np.clip((q - o) / np.where(span > 0, span, 1.0), 0.0, 1.0) * (c - ICUB_LOWER)
    out = np.where(span >= FINGER_RANGE_MIN_RAD, mapped, q)
    return np.clip(out, ICUB_LOWER, ICUB_UPPER)


@functools.lru_cache(maxsize=8)
def _turn_matrix(q: tuple[float, float, float, float]) -> F64:
    return mat_from_quat(np.asarray(q, dtype=np.float64))


def retarget(obs: HandObservation, side: Side, cfg: RetargetConfig) -> Retargeted | None:
    """iCub targets for a world-frame observation of a ``side`` hand; None if no palm frame exists."""
    kp = obs.keypoints
    R: F64 | None = None
    have_dir = obs.normal is not None and obs.direction is not None
    if have_dir and (cfg.orientation == "device" or kp is None):
        assert obs.normal is not None and obs.direction is not None
        R = palm_frame_from_normal(obs.normal, obs.direction)
    if R is None and kp is not None:
        R = palm_frame_from_keypoints(kp, side)
    if R is None:
        return None
    if cfg.palm_turn_wxyz != (1.0, 0.0, 0.0, 0.0):
        R = R @ _turn_matrix(cfg.palm_turn_wxyz)
    sign = 1.0 if side == "right" else -1.0
    ox, oy, oz = cfg.knuckle_offset_palm
    offset = np.array([ox, sign * oy, oz])
    if kp is not None:
        knuckles = (kp[5] + kp[9] + kp[13] + kp[17]) * 0.25
        local = (kp - knuckles) @ R
        local[:, 1] *= sign
        fingers = fingers_from_keypoints(local, cfg)
        curl = float(fingers[5:].sum()) / 3.0
        grab = (
            obs.grab
            if obs.grab is not None
            else _ramp(curl, cfg.grab_curl_open_rad, cfg.grab_curl_closed_rad)
        )
        pinch = obs.pinch if obs.pinch is not None else _estimate_pinch(kp[[4, 8]], cfg)
        if cfg.finger_open_rad is not None and cfg.finger_fist_rad is not None:
            fingers = _own_range(fingers, cfg.finger_open_rad, cfg.finger_fist_rad)
        if cfg.fist_curl_rad is not None and cfg.fist_shift_m != (0.0, 0.0, 0.0):
            c0, c1 = cfg.fist_curl_rad
            back = min(1.0, max(0.0, (curl - c0) / (c1 - c0))) * np.asarray(cfg.fist_shift_m)
            knuckles = knuckles - back
            kp = kp - back
    else:
        knuckles = obs.p_palm + cfg.palm_to_knuckles_m * R[:, 0]
        grab = obs.grab if obs.grab is not None else _estimate_grab(obs, cfg)
        pinch = obs.pinch if obs.pinch is not None else _estimate_pinch(obs.tips, cfg)
        fingers = synergy_fingers(grab, pinch, cfg)
    return Retargeted(knuckles - R @ offset, R, fingers, float(grab), float(pinch), kp)
