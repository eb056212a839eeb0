"""The webcam calibration ("hold your hand up, open, then make a fist") on the real MediaPipe
recording, and the landmark socket taking it from a stream header (over a real TCP connection)."""

from __future__ import annotations

import dataclasses
import json
import socket
from pathlib import Path

import numpy as np
import pytest

from app.hand.calibration import Calibration, CalibrationError, apply_calibration, calibrate
from app.hand.filters import GrabHoldConfig
from app.hand.landmark_socket import LandmarkSocketSource
from app.hand.landmarks import read_landmark_recording
from app.hand.pipeline import HandConfig, pipeline_for
from app.hand.retarget import RetargetConfig

REC = Path(__file__).resolve().parents[1] / "data" / "recordings" / "landmarks" / "hand-video-mediapipe.json"


def _poses() -> tuple[list, list, list[dict]]:
    """The recording's most open and most closed frames (by the default grab), and its raw records."""
    samples = [s for s in read_landmark_recording(REC).samples if s.hands]
    pipe = pipeline_for("camera", HandConfig(), "test")
    grabs = np.array([pipe.process(s).grab for s in samples])
    order = np.argsort(grabs)
    k = len(samples) // 6
    raw = json.loads(REC.read_text())
    return [samples[i] for i in order[:k]], [samples[i] for i in order[-k:]], raw["frames"]


def test_calibration_maps_the_open_hand_to_the_rest_point_and_spans_open_to_fist() -> None:
    open_hand, fist, _ = _poses()
    cal = calibrate(open_hand, fist)
    cfg = apply_calibration(HandConfig(), cal)
    p_open = np.median([s.hands[0].p_palm for s in open_hand], axis=0)
    np.testing.assert_allclose(cal.p_device_rest, p_open)
    np.testing.assert_allclose(cfg.camera_anchor.point(p_open), cfg.camera_anchor.p_world_rest, atol=1e-9)
    # at rest, out of the robot's way: where the mouse hand starts a robot-to-human round
    from app.hand.calibration import REST_WORLD_M
    from app.handover.participant import default_hand_start

    assert cfg.camera_anchor.p_world_rest == REST_WORLD_M
    np.testing.assert_allclose(REST_WORLD_M, default_hand_start("r2h").p_world_palm)
    assert cal.grab_curl_open_rad < cal.grab_curl_closed_rad
    # with this participant's thresholds their open hand reads open and their fist closed
    pipe = pipeline_for("camera", cfg, "calibrated")
    g_open = [pipe.process(s).grab for s in open_hand[-5:]]
    pipe = pipeline_for("camera", cfg, "calibrated")
    g_fist = [pipe.process(s).grab for s in fist[-5:]]
    assert max(g_open) < 0.5 < min(g_fist), (g_open, g_fist)
    assert Calibration.from_json(json.loads(json.dumps(cal.as_json()))) == cal


def _angle_deg(R: np.ndarray, Q: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R.T @ Q) - 1.0) / 2.0, -1.0, 1.0))))


def test_calibration_turns_the_hand_held_up_into_the_hand_held_out() -> None:
    """Held up to the camera the open hand is ~100 degrees from the simulated hand's ready pose (fingers
    to the robot, thumb up); calibrated, it is that pose, and a turn of the real hand about a world axis
    turns the simulated hand by as much about the same axis."""
    from app.hand.pipeline import default_palm_rotation
    from app.hand.retarget import retarget
    from app.transforms import mat_from_quat

    open_hand, fist, _ = _poses()
    ready = default_palm_rotation("right")
    plain = pipeline_for("camera", HandConfig(), "plain")
    before = [mat_from_quat(plain.process(s).q_world_palm) for s in open_hand]
    assert np.median([_angle_deg(R, ready) for R in before]) > 60.0
    cal = calibrate(open_hand, fist)
    cfg = apply_calibration(HandConfig(), cal)
    turned = pipeline_for("camera", cfg, "calibrated")
    after = [mat_from_quat(turned.process(s).q_world_palm) for s in open_hand]
    assert np.median([_angle_deg(R, ready) for R in after]) < 15.0
    # per frame (no filter): between two moments the simulated hand turns as the real one did, about
    # the same world axes, and its knuckles stay on the real hand's knuckles
    anchor = cfg.camera_anchor
    obs = [anchor.observation(s.hands[0]) for s in (open_hand[0], fist[-1])]
    raw = [retarget(o, "right", RetargetConfig()) for o in obs]
    # (without the closing artefact's correction, which moves the fist's palm on purpose)
    unshifted = dataclasses.replace(cfg.retarget, fist_shift_m=(0.0, 0.0, 0.0))
    cooked = [retarget(o, "right", unshifted) for o in obs]
    assert all(r is not None for r in raw + cooked)
    R0, R1 = (r.R_world_palm for r in raw)  # type: ignore[union-attr]
    C0, C1 = (r.R_world_palm for r in cooked)  # type: ignore[union-attr]
    assert _angle_deg(R1 @ R0.T, np.eye(3)) > 5.0  # the real hand did turn
    np.testing.assert_allclose(C1 @ C0.T, R1 @ R0.T, atol=1e-9)
    knuckle = np.array(RetargetConfig().knuckle_offset_palm)
    for r, c in zip(raw, cooked, strict=True):
        np.testing.assert_allclose(
            c.p_world_palm + c.R_world_palm @ knuckle, r.p_world_palm + r.R_world_palm @ knuckle, atol=1e-9
        )
    assert Calibration.from_json(json.loads(json.dumps(cal.as_json()))) == cal
    with pytest.raises(ValueError, match="palm_turn_wxyz"):
        Calibration.from_json({**cal.as_json(), "palm_turn_wxyz": [2.0, 0.0, 0.0, 0.0]})
    with pytest.raises(ValueError, match="palm_turn_wxyz"):
        RetargetConfig(palm_turn_wxyz=(0.5, 0.0, 0.0, 0.0))


def test_calibration_opens_the_relaxed_open_hand_flat_and_keeps_the_fist() -> None:
    """A relaxed open hand bends the fingers (the iCub fingertips would push the bar as the
    hand comes around it); calibrated, the open hand's flexion joints are straight and the fist still
    closes as far as the participant's fist did, and the grab reads the same."""
    from app.hand.frame import ICUB_JOINTS
    from app.hand.retarget import ICUB_LOWER, retarget

    open_hand, fist, _ = _poses()
    cal = calibrate(open_hand, fist)
    cfg = apply_calibration(HandConfig(), cal)
    # the fingers' flexion joints (the thumb's base barely moves between the two poses: left as is)
    flex = [
        i
        for i, j in enumerate(ICUB_JOINTS)
        if j.split("_")[0] in ("index", "medium", "pinky") and "add" not in j
    ]
    anchor = cfg.camera_anchor

    def mean_flexion(samples: list, rc: RetargetConfig) -> float:
        out = [retarget(anchor.observation(s.hands[0]), "right", rc) for s in samples]
        return float(np.mean([r.fingers[flex] for r in out if r is not None]))

    relaxed, flat = mean_flexion(open_hand, RetargetConfig()), mean_flexion(open_hand, cfg.retarget)
    assert relaxed > 0.2 and flat < 0.6 * relaxed, (relaxed, flat)
    fist_raw, fist_cal = mean_flexion(fist, RetargetConfig()), mean_flexion(fist, cfg.retarget)
    assert fist_cal > 0.6 * fist_raw, (
        fist_raw,
        fist_cal,
    )  # stretched from the open hand: the median fist is kept
    assert ICUB_LOWER[flex].max() == 0.0
    with pytest.raises(ValueError, match="come together"):
        RetargetConfig(finger_open_rad=cal.finger_open_rad)
    with pytest.raises(ValueError, match="finger_fist_rad"):
        RetargetConfig(finger_open_rad=cal.finger_open_rad, finger_fist_rad=(0.0,) * 3)


def test_closing_the_hand_in_place_keeps_the_simulated_hand_in_place() -> None:
    """A monocular camera reads a fist farther away than the open hand held in the same place (the
    video's hand closing in place, frames 243-262, reads ~20 cm back): the calibration measures that
    shift between its two poses and takes it back in proportion to the curl."""
    open_hand, fist, _ = _poses()
    cal = calibrate(open_hand, fist)
    assert cal.fist_curl_rad is not None and float(np.linalg.norm(cal.fist_shift_m)) > 0.05
    # the calibration's own effect, without the camera pipelines' grab steadying (test_hand_grab_hold)
    cfg = dataclasses.replace(apply_calibration(HandConfig(), cal), camera_grab_hold=GrabHoldConfig())
    plain = dataclasses.replace(cfg, retarget=dataclasses.replace(cfg.retarget, fist_shift_m=(0.0, 0.0, 0.0)))
    travel = {}
    for name, c in (("plain", plain), ("corrected", cfg)):
        pipe = pipeline_for("camera", c, name)
        frames = [(s.index, pipe.process(s)) for s in read_landmark_recording(REC).samples]
        closing = [f for i, f in frames if 243 <= i <= 262]
        assert closing[0].grab < 0.5 < closing[-1].grab  # it does close
        travel[name] = max(float(np.linalg.norm(f.p_world_palm - closing[0].p_world_palm)) for f in closing)
    assert travel["plain"] > 0.15, travel
    assert travel["corrected"] < 0.55 * travel["plain"], travel
    # and a hand that moved between the poses is asked to try again
    moved = [
        dataclasses.replace(
            s,
            hands=(
                dataclasses.replace(
                    s.hands[0],
                    p_palm=s.hands[0].p_palm + [0, 0, 0.5],
                    keypoints=s.hands[0].keypoints + [0, 0, 0.5],
                ),
            ),
        )
        for s in fist
    ]
    with pytest.raises(CalibrationError, match="keep it in place"):
        calibrate(open_hand, moved)


def test_calibration_refuses_too_few_frames_or_no_fist() -> None:
    open_hand, fist, _ = _poses()
    with pytest.raises(CalibrationError, match="open hand"):
        calibrate(open_hand[:1], fist)
    with pytest.raises(CalibrationError, match="fist looked like the open hand"):
        calibrate(open_hand, open_hand)
    with pytest.raises(ValueError, match="grab_curl_open_rad"):
        RetargetConfig(grab_curl_open_rad=2.0, grab_curl_closed_rad=1.0)


def test_landmark_socket_takes_a_calibration_header() -> None:
    open_hand, fist, frames = _poses()
    cal = calibrate(open_hand, fist)
    src = LandmarkSocketSource("127.0.0.1", 0)
    with src, socket.create_connection(("127.0.0.1", src.port), timeout=5) as conn:
        lines = [json.dumps({"format": "zerog-handover.landmarks", "version": 1, "fps": 30})]
        lines += [json.dumps(r) for r in frames[:20]]
        lines.append(json.dumps({"calibration": {**cal.as_json(), "p_device_rest": ["x", 0, 0]}}))  # bad
        lines.append(json.dumps({"calibration": cal.as_json()}))
        lines += [json.dumps(r) for r in frames[20:40]]
        conn.sendall(("\n".join(lines) + "\n").encode())
        assert src.wait_for_frames(40, timeout_s=10.0)
    assert src.calibration == cal
    assert src.bad_lines == 1
