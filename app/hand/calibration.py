"""A participant's webcam calibration: "hold your hand up, open, then make a fist".

From the camera landmarks of the two poses (DeviceSamples in the camera frame, metres):
- workspace: the open hand's median palm position becomes the camera anchor's ``p_device_rest``,
  so the hand held where the participant held it maps to the world rest point ``REST_WORLD_M``
  (in front of the participant, 20 cm to their right of where the robot holds the bar out: out of
  the robot's way, as the mouse hand starts a robot-to-human round), whatever the camera's placement;
- grab thresholds: the median finger curl of the open hand and of the fist (the iCub joints
  ``retarget`` makes of them, index/middle/pinky summed / 3, rad) become ``grab_curl_open_rad`` and
  ``grab_curl_closed_rad``, moved ``margin`` of the way towards each other so that this participant's
  relaxed open hand reads 0 and a fist 1;
- the hand's turn: the open hand's mean palm orientation (as mapped into the world) becomes the ready
  pose of the simulated hand (``default_palm_rotation``: fingers towards the robot, thumb up, palm
  to the side), a fixed turn in the palm frame (``RetargetConfig.palm_turn_wxyz``). A hand held up to
  a webcam faces the camera, fingers up, which would be the iCub hand's palm pushed flat at the robot;
  with the turn, that hand is the hand held out to take the bar, and turning the real hand turns the
  simulated one about the same world axes;
- the fingers' range: the two poses' median iCub joints (``RetargetConfig.finger_open_rad`` /
  ``finger_fist_rad``): this participant's relaxed open hand opens the iCub hand flat, their fist closes
  it as far as their fist does;
- the closing artefact: the fist is held where the open hand was, yet a monocular camera reads it
  elsewhere (on the real video 23 cm farther away); that shift (world frame) and the two poses' curls
  become ``RetargetConfig.fist_shift_m`` / ``fist_curl_rad``, so that closing the hand in place keeps
  the simulated hand in place (a shift over ``MAX_FIST_SHIFT_M`` is a hand that moved: try again).
The scale stays the anchor's (monocular depth is approximate: ``app.hand.landmarks``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.hand.frame import N_FINGER_JOINTS
from app.hand.mapping import mirror_observation
from app.hand.observation import DeviceSample, other_side
from app.hand.pipeline import HandConfig, default_palm_rotation
from app.hand.retarget import MAX_FIST_SHIFT_M, retarget
from app.transforms import mat_from_quat, quat_from_mat

__all__ = ["Calibration", "CalibrationError", "apply_calibration", "calibrate"]

#: Where a calibrated webcam hand rests (palm, m, world): the robot-to-human round's hand start
#: (``app.handover.participant.default_hand_start``; a test holds them equal). The uncalibrated
#: anchor's rest (0.13, 0, 0) puts the open fingers ~2 cm from the bar the robot holds out: a few cm of
#: monocular depth error and the hand at rest bumps it.
REST_WORLD_M = (0.02, 0.22, 0.06)
#: Fewest tracked frames of each pose a calibration needs.
MIN_FRAMES = 2


class CalibrationError(ValueError):
    """Why the frames cannot calibrate (shown to the participant: plain words)."""


@dataclass(frozen=True)
class Calibration:
    """p_device_rest: camera frame, m. grab_curl_open_rad / grab_curl_closed_rad: rad. palm_turn_wxyz:
    unit quaternion in the palm frame (see module; identity in calibrations stored before it).
    finger_open_rad / finger_fist_rad: 11 iCub joints each (rad), or None (stored before them)."""

    p_device_rest: tuple[float, float, float]
    grab_curl_open_rad: float
    grab_curl_closed_rad: float
    frames_open: int
    frames_fist: int
    palm_turn_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    finger_open_rad: tuple[float, ...] | None = None
    finger_fist_rad: tuple[float, ...] | None = None
    fist_shift_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    fist_curl_rad: tuple[float, float] | None = None

    def as_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @staticmethod
    def from_json(d: object) -> Calibration:
        """From ``as_json`` data; ValueError naming the field when it is not one."""
        if not isinstance(d, dict):
            raise ValueError("calibration must be an object")
        try:
            p = tuple(float(v) for v in d["p_device_rest"])
            lo, hi = float(d["grab_curl_open_rad"]), float(d["grab_curl_closed_rad"])
            n_open, n_fist = int(d.get("frames_open", 0)), int(d.get("frames_fist", 0))
            q = tuple(float(v) for v in d.get("palm_turn_wxyz", (1.0, 0.0, 0.0, 0.0)))
            fo, ff = d.get("finger_open_rad"), d.get("finger_fist_rad")
            fo = None if fo is None else tuple(float(v) for v in fo)
            ff = None if ff is None else tuple(float(v) for v in ff)
            shift = tuple(float(v) for v in d.get("fist_shift_m", (0.0, 0.0, 0.0)))
            fc = d.get("fist_curl_rad")
            fc = None if fc is None else tuple(float(v) for v in fc)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"calibration: bad or missing field ({exc})") from None
        if len(p) != 3 or not all(np.isfinite(p)) or not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise ValueError(f"calibration: p_device_rest {p} or curls {lo}..{hi} out of range")
        if len(q) != 4 or not all(np.isfinite(q)) or abs(float(np.linalg.norm(q)) - 1.0) > 1e-6:
            raise ValueError(f"calibration: palm_turn_wxyz {q} is not a unit quaternion")
        if (fo is None) != (ff is None) or any(
            v is not None and (len(v) != N_FINGER_JOINTS or not all(np.isfinite(v))) for v in (fo, ff)
        ):
            raise ValueError(
                f"calibration: finger_open_rad, finger_fist_rad: not {N_FINGER_JOINTS} angles each"
            )
        if len(shift) != 3 or not all(np.isfinite(shift)) or max(abs(v) for v in shift) > MAX_FIST_SHIFT_M:
            raise ValueError(
                f"calibration: fist_shift_m {shift} is not 3 numbers within {MAX_FIST_SHIFT_M} m"
            )
        if fc is not None and not (len(fc) == 2 and all(np.isfinite(fc)) and fc[0] < fc[1]):
            raise ValueError(f"calibration: fist_curl_rad {fc} is not (open, fist) curls, open < fist")
        return Calibration(
            (p[0], p[1], p[2]), lo, hi, n_open, n_fist, (q[0], q[1], q[2], q[3]), fo, ff,
            (shift[0], shift[1], shift[2]), None if fc is None else (fc[0], fc[1]),
        )  # fmt: skip


def _curls(
    samples: Sequence[DeviceSample], config: HandConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Palm positions (camera frame, m), finger curls (rad), untuned palm orientations (world, wxyz,
    mirrored as the pipeline mirrors), unmapped iCub finger joints (rad) and iCub palm positions
    (world, m, under ``config``'s anchor) of the samples' first hand."""
    anchor = config.camera_anchor
    plain = dataclasses.replace(
        config.retarget,
        palm_turn_wxyz=(1.0, 0.0, 0.0, 0.0),
        finger_open_rad=None,
        finger_fist_rad=None,
        fist_shift_m=(0.0, 0.0, 0.0),
        fist_curl_rad=None,
    )
    palms, curls, quats, fingers, worlds = [], [], [], [], []
    for s in samples:
        if not s.hands or s.hands[0].keypoints is None:
            continue
        h = s.hands[0]
        side = h.side or config.assume_side
        obs = anchor.observation(dataclasses.replace(h, side=side))
        side = obs.side or side
        if config.mirror == "always" or (config.mirror == "auto" and side != config.sim_side):
            obs = mirror_observation(obs, float(anchor.p_world_rest[1]))
            side = other_side(side)
        r = retarget(obs, side, plain)
        if r is None:
            continue
        palms.append(h.p_palm)
        curls.append(float(r.fingers[5:].sum()) / 3.0)
        quats.append(quat_from_mat(r.R_world_palm))
        fingers.append(r.fingers)
        worlds.append(r.p_world_palm)
    return (
        np.array(palms, dtype=float).reshape(-1, 3),
        np.array(curls, dtype=float),
        np.array(quats, dtype=float).reshape(-1, 4),
        np.array(fingers, dtype=float).reshape(-1, N_FINGER_JOINTS),
        np.array(worlds, dtype=float).reshape(-1, 3),
    )


def _mean_rotation(quats: np.ndarray) -> np.ndarray:
    """The mean of unit wxyz quaternions (n, 4) as a rotation matrix: the principal eigenvector of
    sum q q^T (Markley et al. 2007), which ignores each quaternion's sign."""
    w, v = np.linalg.eigh(quats.T @ quats)
    q = v[:, int(np.argmax(w))]
    return mat_from_quat(q / np.linalg.norm(q))


def calibrate(
    open_hand: Sequence[DeviceSample],
    fist: Sequence[DeviceSample],
    config: HandConfig | None = None,
    margin: float = 0.15,
) -> Calibration:
    """The calibration of one participant and camera (module docstring); CalibrationError if the hand
    was not seen often enough in a pose, or the fist is not more curled than the open hand."""
    config = config or HandConfig()
    p_open, c_open, q_open, f_open, w_open = _curls(open_hand, config)
    _, c_fist, _, f_fist, w_fist = _curls(fist, config)
    if len(c_open) < MIN_FRAMES:
        raise CalibrationError("Your open hand was not seen well enough. Please try again.")
    if len(c_fist) < MIN_FRAMES:
        raise CalibrationError("Your fist was not seen well enough. Please try again.")
    lo, hi = float(np.median(c_open)), float(np.median(c_fist))
    if hi - lo < 0.3:
        raise CalibrationError(
            "The fist looked like the open hand. Please close your hand fully and try again."
        )
    span = hi - lo
    p = np.median(p_open, axis=0)
    turn = quat_from_mat(_mean_rotation(q_open).T @ default_palm_rotation(config.sim_side))
    # the fist held where the open hand was reads elsewhere (monocular depth): that is the artefact
    shift = np.median(w_fist, axis=0) - np.median(w_open, axis=0)
    if float(np.abs(shift).max()) > MAX_FIST_SHIFT_M:
        raise CalibrationError(
            "Your hand moved while making the fist. Please keep it in place and try again."
        )
    return Calibration(
        (float(p[0]), float(p[1]), float(p[2])),
        lo + margin * span,
        hi - margin * span,
        len(c_open),
        len(c_fist),
        (float(turn[0]), float(turn[1]), float(turn[2]), float(turn[3])),
        tuple(float(v) for v in np.median(f_open, axis=0)),
        tuple(float(v) for v in np.median(f_fist, axis=0)),
        (float(shift[0]), float(shift[1]), float(shift[2])),
        (lo, hi),
    )


def apply_calibration(config: HandConfig, cal: Calibration) -> HandConfig:
    """``config`` with the calibration's camera rest point (mapped to ``REST_WORLD_M``), grab
    thresholds, palm turn and finger range."""
    return dataclasses.replace(
        config,
        camera_anchor=dataclasses.replace(
            config.camera_anchor, p_device_rest=cal.p_device_rest, p_world_rest=REST_WORLD_M
        ),
        retarget=dataclasses.replace(
            config.retarget,
            grab_curl_open_rad=cal.grab_curl_open_rad,
            grab_curl_closed_rad=cal.grab_curl_closed_rad,
            palm_turn_wxyz=cal.palm_turn_wxyz,
            finger_open_rad=cal.finger_open_rad,
            finger_fist_rad=cal.finger_fist_rad,
            fist_shift_m=cal.fist_shift_m,
            fist_curl_rad=cal.fist_curl_rad,
        ),
    )
