"""MediaPipe's hand tracker *for the web* on frames of the real hand video: the landmarks a participant's
page computes for them (the HandLandmarker the page runs, in headless Chromium, on the video scaled to
the fake webcam's 320x180), written as a landmark recording.

``tests/handvideo.py`` plans where a webcam's hand goes (its frames moved and scaled in the image) on
these landmarks: the page's own model and image size place a fist 4-6 cm farther from the camera than
the landmarks of ``hand-video-mediapipe.json`` (the full model, on the 1280x720 video) do, enough to
close the hand beside the bar instead of on it.

How: the study server with the browser webcam, a Chromium whose camera loops ``LEAD_S`` of an empty
(black) image, then each wanted frame held still for ``HOLD_S`` and followed by ``GAP_S`` of the empty
image, and the page's records as they reach the server (``BrowserWebcam._line``), with their capture
times. The first tracked record after the long empty run starts hold 0; hold j's records are those
captured from ``j * (HOLD_S + GAP_S)`` after it (less a second: the first one is late by the page's
processing) for ``HOLD_S``; the first ``SKIP`` of each are dropped (the tracker settling), the median of
the rest kept. A frame the page never tracked from a fresh start (a fist held still: its palm
detector does not find it) is left out and named. Run (minutes; writes
``data/recordings/landmarks/hand-video-mediapipe-web.json``)::

    .venv/bin/python -m tools.web_landmarks
"""

from __future__ import annotations

import json
import sys
import tempfile
import threading
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "data" / "recordings" / "landmarks" / "hand-video-mediapipe-web.json"
LEAD_S = 8.0
HOLD_S = 3.5
GAP_S = 2.5
SKIP = 1


def frames_wanted() -> list[int]:
    """The video frames ``tests/handvideo.py`` shows."""
    sys.path.insert(0, str(ROOT / "tests"))
    import handvideo as hv  # type: ignore[import-not-found]

    return sorted({hv.STILL_OPEN, hv.STILL_FIST, *hv.CLOSING, *hv.CALIBRATION_FRAMES})


def record(frames: list[int]) -> list[dict[str, Any]]:
    """One record per frame (module docstring): ``frame``, ``handedness``, ``image``, ``world``."""
    sys.path.insert(0, str(ROOT / "tests"))
    import handvideo as hv  # type: ignore[import-not-found]
    from webkit import webcam_session  # type: ignore[import-not-found]

    from app.web._webcam import BrowserWebcam

    shots: list[Any] = [hv.Shot(hv.NO_HAND)] * round(LEAD_S * hv.FPS)
    for i in frames:
        shots += [hv.Shot(i)] * round(HOLD_S * hv.FPS) + [hv.Shot(hv.NO_HAND)] * round(GAP_S * hv.FPS)
    tmp = Path(tempfile.mkdtemp(prefix="web-landmarks-"))
    cam = tmp / "frames.mjpeg"
    hv.mjpeg(cam, shots)
    seen: list[dict[str, Any]] = []
    lock = threading.Lock()
    saved = BrowserWebcam._line

    def line(self: Any, rec: dict[str, Any]) -> Any:
        with lock:
            seen.append(dict(rec))
        return saved(self, rec)

    BrowserWebcam._line = line  # type: ignore[method-assign]
    try:
        with webcam_session("weblandmarks", tmp / "studies", "web-landmarks", cam) as page:
            with lock:
                n0 = len(seen)
            page.wait_for_timeout(int(2 * len(shots) / hv.FPS * 1000) + 2000)  # two loops
            with lock:
                recs = seen[n0:]
    finally:
        BrowserWebcam._line = saved  # type: ignore[method-assign]
    t0 = None  # the first tracked record after an empty run of >= LEAD_S - 2 s (capture time, s)
    empty_since = None
    for r in recs:
        if not r.get("world"):
            empty_since = float(r["t"]) if empty_since is None else empty_since
        else:
            if empty_since is not None and float(r["t"]) - empty_since >= LEAD_S - 2.0:
                t0 = float(r["t"])
                break
            empty_since = None
    if t0 is None:
        raise SystemExit("never saw the loop's long empty lead: run it again on a quieter machine")
    period = HOLD_S + GAP_S
    out = []
    for j, i in enumerate(frames):
        lo = t0 + j * period - 1.0
        held = [r for r in recs if r.get("world") and lo <= float(r["t"]) < lo + HOLD_S + 0.5]
        kept = held[SKIP:] or held
        if not kept:
            print(f"frame {i}: not tracked from a fresh start; left out")
            continue
        out.append(
            {
                "frame": i,
                "t": i / hv.FPS,
                "handedness": kept[0]["handedness"],
                "image": np.median([r["image"] for r in kept], axis=0).round(5).tolist(),
                "world": np.median([r["world"] for r in kept], axis=0).round(5).tolist(),
                "n": len(kept),
            }
        )
    return out


def main() -> None:
    frames = frames_wanted()
    recs = record(frames)
    doc = {
        "source": (
            "MediaPipe HandLandmarker for the web (npm @mediapipe/tasks-vision 1.2.3, hand_landmarker.task "
            "float16/1, CPU, in a worker, as the participant's page runs it) in headless Chromium, on "
            "frames of "
            "data/recordings/video/hand-video-0-399.mp4 scaled to 320x180 (the fake webcam of "
            "tests/test_e2e_webcam.py), each held still for 3.5 s between empty images; per frame the "
            "median of its records (tools/web_landmarks.py)"
        ),
        "fps": 30.0,
        "image_size": [320, 180],
        "labels": "true",
        "landmark_order": "MediaPipe 21: 0 wrist, 1-4 thumb CMC/MCP/IP/TIP, 5-8 index MCP/PIP/DIP/TIP, "
        "9-12 middle, 13-16 ring, 17-20 pinky",
        "frames": recs,
    }
    OUT.write_text(json.dumps(doc, indent=1) + "\n")
    print(
        f"wrote {OUT} ({len(recs)} frames, records per frame {min(r['n'] for r in recs)}-"
        f"{max(r['n'] for r in recs)})"
    )


if __name__ == "__main__":
    main()
