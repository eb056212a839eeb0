"""End to end in a real headless Chromium whose webcam is a real hand video: the participant's own
webcam, tracked in the page by MediaPipe's HandLandmarker (served by the study server), is calibrated and
drives the iCub hand onto the bar the robot holds out in a robot-to-human round, where its own grab takes
the bar.

Chromium plays ``data/recordings/video/hand-video-0-399.mp4`` (a real right hand opening, closing and
turning) as its camera, as ``tests/handvideo.py`` cuts it: the open hand and the fist for the
calibration, then the hand moving onto the bar, closing there and pulling it back (its frames moved and
scaled in the image, as a camera sees a hand move; MJPEG, looped by Chromium). The test acts only
through the page (the input folder's dropdown and buttons, the preview's caption, the round's buttons)
and reads the result back from the study's files (``session.json``, ``study.recorder.read_round``),
never from server state.

The round is the hand's own: the robot lets go into the hand the webcam closed on the bar
("delivered"). The page tracks 8-10 frames a second here (MediaPipe's HandLandmarker on the CPU in a
worker, ~35 ms a frame, the rest waiting on software WebGL); with the legacy GPU tracker it was ~1-2 a
second, the hand moved in 1-2 cm steps, and in 7 runs the robot let go before the hand closed.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import SMALL, TINY, BrowserKit, needs_chromium
from handvideo import GRASP_AIM, bar_in_palm, calibration_shots, mjpeg, reach_shots, reach_target
from webkit import choose_input, launch_with_camera, serve_webcam_study

from app.handover.participant import GRASP_IN_PALM
from app.transforms import mat_from_quat
from app.web._webcam import vendor_problem
from study.recorder import read_round

TOML = """
retract_s = 1.5
[poses]
start = [-0.75, 0.0, -0.06]
retract = [-0.6, -0.1, -0.06]
[motion]
v_max = 0.25
a_max = 0.4
"""

pytestmark = [
    pytest.mark.heavy,
    pytest.mark.browser,
    pytest.mark.slow,
    needs_chromium,
    pytest.mark.skipif(vendor_problem() is not None, reason=str(vendor_problem())),
]


def _wait_text(locator: Any, text: str, timeout_s: float) -> None:
    """Until the element's text contains ``text`` (polled a few times a second, as a person glances)."""
    end = time.monotonic() + timeout_s
    while text not in locator.inner_text(timeout=10_000):
        assert time.monotonic() < end, f"never said {text!r}: {locator.inner_text()!r}"
        time.sleep(0.2)


def test_own_webcam_moves_the_hand_in_a_recorded_round(tmp_path: Path) -> None:
    from playwright.sync_api import sync_playwright

    from app.handover.config import load_config

    cam = tmp_path / "hand.mjpeg"
    shots = calibration_shots() + reach_shots()
    assert mjpeg(cam, shots) == len(shots)
    (tmp_path / "round.toml").write_text(TOML)
    app = serve_webcam_study(
        "webcam",
        tmp_path / "studies",
        "webcam-test-token",
        practice_s=0.5,
        round_config=load_config(tmp_path / "round.toml"),
        scene_rate_hz=20.0,
    )
    requests: list[str] = []
    try:
        code = app.manager.create_participant("P01")[1]
        with sync_playwright() as p:
            browser = launch_with_camera(p, cam)
            try:
                page = browser.new_context(viewport=SMALL).new_page()
                page.on("request", lambda r: requests.append(r.url))
                BrowserKit.enter_code(page, app.participant_url, code)
                page.get_by_role("button", name="Start round").wait_for(timeout=30000)
                choose_input(page, "Webcam (your browser)")
                page.get_by_text("Using: Webcam (your browser)").wait_for(timeout=15000)
                preview = page.locator("#zerog-webcam").inner_text(timeout=15000)
                assert "video stays in this browser" in preview
                page.set_viewport_size(TINY)  # SwiftShader: the smaller the view, the more CPU for MediaPipe
                page.get_by_text("Hand tracked").wait_for(timeout=120000)  # wasm, graph and models load
                page.set_viewport_size(SMALL)
                calibrated = False
                state = page.locator("#zerog-webcam-state")
                for _ in range(4):  # a prompt that caught the other pose asks to try again, as a person would
                    # as the person brings the open hand into view (the preview says so), they press
                    _wait_text(state, "No hand in view", 120)
                    _wait_text(state, "Hand tracked", 60)
                    page.get_by_role("button", name="Calibrate my hand").click(force=True)
                    page.get_by_text("Hold your hand up").first.wait_for(timeout=15000)
                    page.get_by_text("Now make a fist").first.wait_for(timeout=60000)
                    done = page.get_by_text("Calibrated:").or_(page.get_by_text("try again"))
                    done.first.wait_for(timeout=60000)
                    if page.get_by_text("Calibrated:").count() > 0:
                        calibrated = True
                        break
                assert calibrated, page.locator("#zerog-webcam").inner_text()
                page.get_by_role("button", name="Start round").click(force=True)
                page.set_viewport_size(TINY)
                page.get_by_text("The robot contributed").wait_for(timeout=180000)  # the questionnaire
            finally:
                browser.close()
    finally:
        app.stop()
    # no file came from anywhere but the study server
    elsewhere = [
        u for u in requests if not u.startswith(("blob:", "data:")) and not u.startswith(app.participant_url)
    ]
    assert requests and not elsewhere, elsewhere[:3]
    assert any("/zerog/vendor/mediapipe-tasks-vision/" in u for u in requests)
    rounds = sorted((tmp_path / "studies").rglob("round-*.mcap"))
    assert rounds, "no round was recorded"
    (session,) = [json.loads(p.read_text()) for p in (tmp_path / "studies").rglob("session.json")]
    outcome = session["rounds"][0]["attempts"][-1]["outcome"]
    print("the webcam round:", outcome)
    # the hand's own grab took the bar: the robot let go into it
    assert outcome["success"] is True and outcome["reason"] == "delivered", outcome
    log = read_round(rounds[-1])
    assert [m["to_state"] for _, m in log["/fsm"]][-1] in ("done", "failed")
    hand = log["/hand"]
    tracked = [m for _, m in hand if m["tracked"]]
    assert len(tracked) >= 0.3 * len(hand), f"{len(tracked)} of {len(hand)} hand samples tracked"
    p = np.array([m["p"] for m in tracked])
    fingers = np.array([m["fingers"] for m in tracked])
    # the webcam hand moved: the palm travelled and the fingers changed (the video opens and closes it)
    assert float(np.ptp(p, axis=0).max()) > 0.01, np.ptp(p, axis=0)
    assert float(np.ptp(fingers, axis=0).max()) > 0.2, np.ptp(fingers, axis=0)
    # and it went where the camera's hand went: the bar held out came into the middle of its grasp box,
    # within 3 cm of the planned point, and it rested out of the robot's way (the calibrated rest)
    aim = np.array([bar_in_palm(np.asarray(m["p"]), np.asarray(m["q"]), reach_target()) for m in tracked])
    near = float(np.min(np.linalg.norm(aim - GRASP_AIM, axis=1)))
    assert near < 0.03, near
    grasp = np.array(
        [np.asarray(m["p"]) + mat_from_quat(np.asarray(m["q"])) @ GRASP_IN_PALM for m in tracked]
    )
    assert float(np.max(grasp[:, 1])) > 0.15  # at rest, 20 cm to the participant's right
    # the hand's own grab: with this participant's calibrated thresholds the video's open hand reads
    # open and its fist closed (grab is what the simulation's grasp follows)
    grab = np.array([m["grab"] for m in tracked])
    assert grab.min() < 0.5 < grab.max(), (grab.min(), grab.max())
