"""What a hand-tracking device saw, before mapping into the world: the common input of the pipeline.

Every device parser (Leap frames, MediaPipe landmark records) turns one device frame into a
``DeviceSample``: a time and zero or more ``HandObservation``s, in the *device* frame but already in
SI units (metres). ``app.hand.pipeline`` then maps them into the world, retargets and filters them.

Keypoints use MediaPipe's 21-point order for every device (Leap joints are converted to it):
0 wrist; 1-4 thumb CMC, MCP, IP, tip; 5-8 index MCP, PIP, DIP, tip; 9-12 middle; 13-16 ring;
17-20 pinky.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.hand.frame import Side
from app.transforms import F64

__all__ = [
    "FINGER_NAMES",
    "FINGER_POINTS",
    "N_KEYPOINTS",
    "THUMB_POINTS",
    "WRIST",
    "DeviceSample",
    "HandObservation",
    "finite_vec",
    "other_side",
    "unit_vec",
]

N_KEYPOINTS = 21
WRIST = 0
THUMB_POINTS = (1, 2, 3, 4)  # CMC, MCP, IP, tip
# (MCP, PIP, DIP, tip) of index, middle, ring, pinky.
FINGER_POINTS = ((5, 6, 7, 8), (9, 10, 11, 12), (13, 14, 15, 16), (17, 18, 19, 20))
FINGER_NAMES = ("thumb", "index", "middle", "ring", "pinky")  # Leap finger `type` 0..4


def other_side(side: Side) -> Side:
    """The opposite hand."""
    return "left" if side == "right" else "right"


@dataclass(frozen=True, slots=True)
class HandObservation:
    """One hand as a device reported it, in the device frame, metres.

    side: the hand's *geometric* handedness in the device frame (None when the device does not say).
    p_palm: (3,) palm centre (Leap ``palmPosition``; for landmarks the estimated hand centre).
    normal: (3,) unit palm normal (the direction the palm faces), or None.
    direction: (3,) unit vector from the palm towards the fingers, or None.
    keypoints: (21, 3) joint positions in MediaPipe order, or None (fingertips-only devices).
    tips: (5, 3) fingertip positions by finger type (thumb..pinky), NaN rows for fingers not seen;
        None when the device gives no fingertips or no finger identities.
    n_tips: number of fingertips the device reported (identified or not).
    grab, pinch: 0..1 strengths when the device reports them, else None.
    sphere_radius_m: Leap's grasp-sphere radius, or None.
    hand_id: the device's id for this hand (continuity across frames), or None.
    """

    side: Side | None
    p_palm: F64
    normal: F64 | None = None
    direction: F64 | None = None
    keypoints: F64 | None = None
    tips: F64 | None = None
    n_tips: int = 0
    grab: float | None = None
    pinch: float | None = None
    sphere_radius_m: float | None = None
    hand_id: int | None = None


@dataclass(frozen=True, slots=True)
class DeviceSample:
    """One device frame: its time and the hands in it (possibly none).

    t_s: seconds since the source's first frame. index: frame number in the source (for messages).
    dropped: reasons for hands the parser discarded as invalid (NaN, absurd coordinates, ...).
    """

    t_s: float
    hands: tuple[HandObservation, ...]
    index: int = 0
    dropped: tuple[str, ...] = ()

    @property
    def n_hands(self) -> int:
        """Number of valid hands in the frame."""
        return len(self.hands)


def finite_vec(value: object, n: int) -> F64 | None:
    """``value`` as a finite float64 vector of length n, or None when it is not one."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        return None
    return a


def unit_vec(value: object) -> F64 | None:
    """``value`` as a finite unit 3-vector (normalised here), or None if it is not one or near zero."""
    a = finite_vec(value, 3)
    if a is None:
        return None
    n = float(np.linalg.norm(a))
    if n < 1e-6:
        return None
    return a / n
