"""A webcam's view of a real hand that reaches for the bar, takes it and pulls it away: the real hand
video (``data/recordings/video/hand-video-0-399.mp4``), its frames moved and scaled in the image as a
camera sees a hand move across its view and towards it.

The video's hand opens, closes and turns in place; a participant taking the bar also moves the hand.
A *shot* is one camera frame: a frame of the video and an image transform (scale ``s`` about the image
centre, then a shift ``du, dv`` in image widths and heights). Where the hand must be is solved on the
landmarks the participant's page computes for those frames (``data/recordings/landmarks/
hand-video-mediapipe-web.json``, made by ``tools/web_landmarks.py``; transformed the same way) through
the project's own landmark pipeline with the calibration those frames give: the shots put the hand's
grasp point by the bar the robot holds out, open, then close it there, then pull it back.

``reach_shots`` are the camera's frames at 30 frames/s, ``mjpeg`` writes them for Chromium's fake
camera, ``landmark_records`` gives the recorded landmarks of the same shots (the headless check).
"""

from __future__ import annotations

import copy
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.handover.participant import REACH_X_M, REACH_Z_M

ROOT = Path(__file__).resolve().parents[1]
VIDEO = ROOT / "data" / "recordings" / "video" / "hand-video-0-399.mp4"
LANDMARKS = ROOT / "data" / "recordings" / "landmarks" / "hand-video-mediapipe-web.json"
FPS = 30.0
#: The hand closing (open at 243, a fist by 262), and a still open and a still fist frame.
CLOSING = tuple(range(243, 263))
STILL_OPEN = 343
STILL_FIST = 262
#: What the calibration sees: the open hand held up, still, then the fist.
CALIBRATION_FRAMES = (STILL_OPEN, STILL_FIST)
#: How far the pull takes the hand back towards the participant (m, world +x).
PULL_M = 0.15
#: Where the shots put the bar in the palm frame (m): the middle of the hand's grasp box (REACH_X_M,
#: REACH_Z_M of ``app.handover.participant``), in the middle of the palm's width.
GRASP_AIM = np.array([sum(REACH_X_M) / 2, 0.0, sum(REACH_Z_M) / 2])
#: Where the hand comes from onto the bar: from the participant's right (world +y), palm first, as a
#: person takes a bar held out to them (m, from the bar).
SIDE_M = 0.10


#: A shot of no hand: an empty (black) image.
NO_HAND = -1


@dataclass(frozen=True)
class Shot:
    """One camera frame: video frame ``frame`` (``NO_HAND``: none), scaled by ``s`` about the image
    centre, shifted by ``du, dv`` (image widths, heights)."""

    frame: int
    s: float = 1.0
    du: float = 0.0
    dv: float = 0.0


def _records() -> dict[int, dict[str, Any]]:
    """The page's landmarks of the frames it was run on, by frame index."""
    return {int(r["frame"]): r for r in json.loads(LANDMARKS.read_text())["frames"]}


def landmark_config() -> Any:
    """How to read those landmarks: their file's ``labels`` (the page's tracker names the true hand)."""
    from app.hand.landmarks import LandmarkConfig

    return LandmarkConfig(labels=json.loads(LANDMARKS.read_text()).get("labels", "selfie"))


def landmark_record(rec: dict[str, Any], shot: Shot, t_s: float) -> dict[str, Any]:
    """The recorded landmarks of ``rec`` as the shot's transformed image shows them, stamped ``t_s``."""
    if shot.frame == NO_HAND:
        return {"t": t_s, "handedness": None, "image": None, "world": None}
    r = copy.deepcopy(rec)
    r["t"] = t_s
    r.pop("frame", None)
    r.pop("n", None)
    if r.get("image"):
        s, du, dv = shot.s, shot.du, shot.dv
        r["image"] = [[0.5 + s * (u - 0.5) + du, 0.5 + s * (v - 0.5) + dv, z * s] for u, v, z in r["image"]]
    return r


def calibration_shots() -> list[Shot]:
    """No hand for 1.5 s (the page says "No hand in view"), then the open hand held still, in place, for
    8 s and the fist for 10 s (the calibration's two prompts: started as the hand comes into view, the
    first reads the open hand and the second the fist)."""
    return [Shot(NO_HAND)] * 45 + [Shot(STILL_OPEN)] * 240 + [Shot(STILL_FIST)] * 300


def calibrated_config() -> Any:
    """The hand configuration the calibration of ``calibration_shots`` gives (as the page would)."""
    from app.hand.calibration import apply_calibration, calibrate
    from app.hand.landmarks import LandmarkParser
    from app.hand.pipeline import HandConfig

    recs = _records()

    def samples(frame: int) -> list[Any]:
        s = LandmarkParser(landmark_config(), strict=False).sample(recs[frame], "calibration", 0.0)
        assert s is not None and s.hands, frame
        return [s] * 4  # held still: the same landmarks every frame

    return apply_calibration(HandConfig(), calibrate(samples(STILL_OPEN), samples(STILL_FIST)))


def _solve(cfg: Any, rec: dict[str, Any], frame: int, bar: np.ndarray, x0: np.ndarray) -> Shot:
    """The shot of ``frame`` that puts the bar point ``bar`` (world, m) at ``GRASP_AIM`` in the palm
    frame the landmark pipeline measures for it (the middle of the hand's grasp box, whatever the
    palm's turn), by least squares."""
    from scipy.optimize import least_squares

    from app.hand.landmarks import LandmarkParser
    from app.hand.pipeline import pipeline_for

    def in_palm(x: np.ndarray) -> np.ndarray:
        shot = Shot(frame, float(x[0]), float(x[1]), float(x[2]))
        sample = LandmarkParser(landmark_config(), strict=False).sample(
            landmark_record(rec, shot, 0.0), "solve"
        )
        assert sample is not None and sample.hands, frame
        f = pipeline_for("camera", cfg, "solve").process(sample)
        return bar_in_palm(f.p_world_palm, f.q_world_palm, bar)

    sol = least_squares(lambda x: in_palm(x) - GRASP_AIM, x0, bounds=([0.5, -0.4, -0.4], [2.5, 0.4, 0.4]))
    return Shot(frame, float(sol.x[0]), float(sol.x[1]), float(sol.x[2]))


def _lerp(a: Shot, b: Shot, u: float, frame: int) -> Shot:
    return Shot(frame, a.s + u * (b.s - a.s), a.du + u * (b.du - a.du), a.dv + u * (b.dv - a.dv))


def reach_target() -> np.ndarray:
    """The bar point the shots take (world, m): on the bar's axis where the robot holds it out."""
    from app.handover.participant import GRASP_IN_PALM, PALM_AT_HANDOVER, R_WORLD_PALM

    return np.asarray(np.asarray(PALM_AT_HANDOVER) + R_WORLD_PALM @ GRASP_IN_PALM)


def bar_in_palm(p_world_palm: np.ndarray, q_world_palm: np.ndarray, bar: np.ndarray) -> np.ndarray:
    """The world point ``bar`` in the palm frame of a palm pose (m; wxyz)."""
    from app.transforms import mat_from_quat

    return np.asarray(
        mat_from_quat(np.asarray(q_world_palm)).T @ (np.asarray(bar) - np.asarray(p_world_palm))
    )


def reach_shots(
    rest_s: float = 3.0,
    in_s: float = 2.0,
    onto_s: float = 4.0,
    wait_s: float = 1.0,
    pull_s: float = 1.5,
    hold_s: float = 8.0,
) -> list[Shot]:
    """The hand at rest (open, in place) ``rest_s``; moved, open, to ``SIDE_M`` beside the bar the
    robot holds out at the handover point over ``in_s``; onto it, palm first, over ``onto_s``; held
    there ``wait_s``; closed there (the video's closing frames, each solved to keep the grasp point on
    the bar; 2 camera frames each); a moment's fist; pulled back ``PULL_M`` towards the participant
    over ``pull_s``; held ``hold_s`` (the robot retracts and the round ends while the hand holds the
    bar)."""
    cfg = calibrated_config()
    recs = _records()
    target = reach_target()
    rest = Shot(STILL_OPEN)
    beside = _solve(
        cfg, recs[STILL_OPEN], STILL_OPEN, target + np.array([0.0, SIDE_M, 0.0]), np.array([1.0, 0.0, 0.0])
    )
    at_bar = _solve(cfg, recs[STILL_OPEN], STILL_OPEN, target, np.array([beside.s, beside.du, beside.dv]))
    closing = [at_bar]
    for i in CLOSING:
        prev = closing[-1]
        closing.append(_solve(cfg, recs[i], i, target, np.array([prev.s, prev.du, prev.dv])))
    fist = _solve(
        cfg, recs[STILL_FIST], STILL_FIST, target, np.array([closing[-1].s, closing[-1].du, closing[-1].dv])
    )
    pulled = _solve(
        cfg,
        recs[STILL_FIST],
        STILL_FIST,
        target + np.array([PULL_M, 0.0, 0.0]),
        np.array([fist.s, fist.du, fist.dv]),
    )
    n = lambda sec: max(1, round(sec * FPS))  # noqa: E731
    shots = [rest] * n(rest_s)
    shots += [_lerp(rest, beside, (k + 1) / n(in_s), STILL_OPEN) for k in range(n(in_s))]
    shots += [_lerp(beside, at_bar, (k + 1) / n(onto_s), STILL_OPEN) for k in range(n(onto_s))]
    shots += [at_bar] * n(wait_s)
    shots += [c for c in closing[1:] for _ in range(2)]
    shots += [fist] * n(0.5)
    shots += [_lerp(fist, pulled, (k + 1) / n(pull_s), STILL_FIST) for k in range(n(pull_s))]
    shots += [pulled] * n(hold_s)
    return shots


def landmark_records(shots: list[Shot], t0_s: float = 0.0) -> list[dict[str, Any]]:
    """The recorded landmarks of ``shots`` at 30 frames/s from ``t0_s`` (s)."""
    recs = _records()
    empty: dict[str, Any] = {}
    return [landmark_record(recs.get(sh.frame, empty), sh, t0_s + k / FPS) for k, sh in enumerate(shots)]


def mjpeg(out: Path, shots: list[Shot], size: tuple[int, int] = (320, 180)) -> int:
    """Write ``shots`` as an MJPEG file (concatenated JPEGs: Chromium's fake camera format) of ``size``
    pixels from the video's frames; the image's edge pixels fill what a transform uncovers. Returns
    the number of frames written."""
    import cv2

    cap = cv2.VideoCapture(str(VIDEO))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(cv2.resize(frame, size, interpolation=cv2.INTER_AREA))
    cap.release()
    w, h = size
    with out.open("wb") as f:
        for sh in shots:
            if sh.frame == NO_HAND:
                ok, jpg = cv2.imencode(".jpg", np.zeros((h, w, 3), np.uint8))
                assert ok
                f.write(jpg.tobytes())
                continue
            m = np.array(
                [[sh.s, 0.0, (0.5 - 0.5 * sh.s + sh.du) * w], [0.0, sh.s, (0.5 - 0.5 * sh.s + sh.dv) * h]]
            )
            img = cv2.warpAffine(
                frames[sh.frame], m, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
            )
            ok, jpg = cv2.imencode(".jpg", img)
            assert ok
            f.write(jpg.tobytes())
    return len(shots)
