"""A webcam hand takes the bar in a robot-to-human round, headless: the landmarks the participant's page
computes on the real hand video's frames (``data/recordings/landmarks/hand-video-mediapipe-web.json``),
moved as ``tests/handvideo.py`` moves the hand (onto the bar held out, closed there, pulled back),
calibrated, through the project's landmark pipeline at the page's 8-10 tracked frames a second (and
at 6, a slower machine's), into a real round (contact physics, the FSM, the impedance controller). The
hand's own grab takes the bar and the robot lets go into it, rigid and compliant."""

from __future__ import annotations

import pytest
from handvideo import FPS, STILL_OPEN, Shot, calibrated_config, landmark_config, landmark_records, reach_shots

from app.hand.landmarks import LandmarkParser
from app.hand.pipeline import pipeline_for
from app.handover.runner import RoundRunner, TrackDriver, run_headless

#: The page tracks about one camera frame in 3 here (8-10 frames/s: software WebGL, 2 cores); 1 in 5
#: on a slower machine.
STRIDES = (3, 5)


def _frames(wait_s: float, stride: int) -> list:
    """HandFrames of the calibrated webcam: the hand at rest ``wait_s``, then the reach."""
    shots = [Shot(STILL_OPEN)] * int(wait_s * FPS) + reach_shots()
    parser = LandmarkParser(landmark_config(), strict=False)
    pipe = pipeline_for("camera", calibrated_config(), "webcam")
    out = []
    for rec in landmark_records(shots)[::stride]:
        sample = parser.sample(rec, "webcam", rec["t"])
        if sample is not None:
            out.append(pipe.process(sample))
    return out


@pytest.mark.parametrize("stride", STRIDES)
@pytest.mark.parametrize("behavior", ["rigid", "compliant"])
def test_the_webcam_hand_takes_the_bar_with_its_own_grab(behavior: str, stride: int) -> None:
    runner = RoundRunner("r2h", behavior)
    res = run_headless(runner, TrackDriver(_frames(24.0, stride)), max_s=120.0)  # the light is green at ~20 s
    assert res["success"] is True and res["reason"] == "delivered", res
    assert runner.world.hand_holding
