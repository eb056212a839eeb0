"""The participant's own webcam (MediaPipe Hands in the page): camera frame to scene update.

A real headless Chromium plays the real hand video (``data/recordings/video/hand-video-0-399.mp4``,
320x180 MJPEG) as its webcam; the study server (``serve``, one session in thread isolation, in
practice) relays its landmarks into the landmark pipeline. All clocks are this machine's wall clock
(browser and server run here), in ms. Per camera frame k:

- capture: the frame's capture time in the page: the newest ``requestVideoFrameCallback``'s
  ``captureTime`` when the page took the frame. Those callbacks come with the page's own frames (1-2
  a second here under software WebGL, 60 with a GPU), so here it is older than the frame taken: an
  upper bound;
- grabbed: when the page took the frame from the video (``createImageBitmap``): the frame is then at
  most one camera frame (33 ms) old, so grabbed -> scene is a lower bound, within 33 ms of the truth;
- in the page between grabbed and sent (webcam.js, webcam_worker.js): its bitmap ready, the worker
  has it, the worker has its result;
- sent: MediaPipe's result for it went onto a websocket: the worker's own landmark socket, or the
  page's connection when that socket is not open (the page's main thread then passes it on);
- received: the server's page-message callback got it;
- published: the landmark source published its HandFrame (pipeline: parse, map, retarget, filter);
- consumed: the run's hand driver first returned that HandFrame (or a later one) to a control tick;
- scene: the participant view's next scene push after that tick (the websocket send; the browser's
  render adds up to one of its frames).

Rows: p50/p90 of capture -> scene and grabbed -> scene (the issue's goal: p50 < 100 ms) and of each
step; the ratio of capture -> scene to the in-page MediaPipe step (capture -> sent) of the same
frames; the page's tracking rate.
"""

from __future__ import annotations

import bisect
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.common import Row

ROOT = Path(__file__).resolve().parents[1]
VIDEO = ROOT / "data" / "recordings" / "video" / "hand-video-0-399.mp4"
COLLECT_S = 60.0
FRAME_MS = 1000.0 / 30.0  # the fake camera's frame period: a frame taken is at most this old


def _mjpeg(out: Path, size: tuple[int, int] = (320, 180)) -> None:
    import cv2

    cap = cv2.VideoCapture(str(VIDEO))
    with out.open("wb") as f:
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            f.write(cv2.imencode(".jpg", cv2.resize(frame, size, interpolation=cv2.INTER_AREA))[1].tobytes())
    cap.release()


def _hooks() -> tuple[dict[str, list[Any]], Any]:
    """Wrap the relay, the landmark source, the hand driver and the scene push to time them."""
    from app.hand.landmark_socket import LandmarkSocketSource
    from app.session import FeedDriver
    from app.web._scene import SceneStream
    from app.web._webcam import BrowserWebcam

    log: dict[str, list[Any]] = {"records": [], "published": [], "consumed": [], "pushed": []}
    lock = threading.Lock()
    saved = (BrowserWebcam._line, LandmarkSocketSource._publish, FeedDriver.frame, SceneStream.push)

    def line(self: Any, rec: dict[str, Any]) -> Any:
        with lock:
            log["records"].append(dict(rec))
        return saved[0](self, rec)

    def publish(self: Any, frame: Any) -> None:
        with lock:
            log["published"].append((time.time() * 1e3, frame.t_s))
        saved[1](self, frame)

    def consume(self: Any, view: Any) -> Any:
        f = saved[2](self, view)
        if f is not None and isinstance(self.source, LandmarkSocketSource):
            with lock:
                log["consumed"].append((time.time() * 1e3, f.t_s))
        return f

    def push(self: Any, scene: Any) -> Any:
        out = saved[3](self, scene)
        with lock:
            log["pushed"].append(time.time() * 1e3)
        return out

    BrowserWebcam._line = line  # type: ignore[method-assign]
    LandmarkSocketSource._publish = publish  # type: ignore[method-assign]
    FeedDriver.frame = consume  # type: ignore[method-assign]
    SceneStream.push = push  # type: ignore[method-assign]

    def restore() -> None:
        BrowserWebcam._line, LandmarkSocketSource._publish, FeedDriver.frame, SceneStream.push = saved  # type: ignore[method-assign]

    return log, restore


_PAGE_TIMES = ("grab_ms", "bitmap_ms", "worker_in_ms", "worker_out_ms")  # webcam.js, webcam_worker.js


def measure(collect_s: float = COLLECT_S, direct: bool = True) -> dict[str, np.ndarray]:
    """Per-frame step times (ms) of one run (module docstring); ``direct``: the worker sends the
    landmarks on the server's landmark socket, else the page's connection carries them."""
    sys.path.insert(0, str(ROOT / "tests"))
    from webkit import webcam_session  # type: ignore[import-not-found]

    log, restore = _hooks()
    tmp = Path(tempfile.mkdtemp(prefix="bench-webcam-"))
    cam = tmp / "hand.mjpeg"
    _mjpeg(cam)
    try:
        kw = {} if direct else {"landmark_port": None}
        with webcam_session("benchwebcam", tmp / "studies", "bench-webcam", cam, **kw) as page:
            n0 = len(log["records"])
            page.wait_for_timeout(int(collect_s * 1000))
            n1 = len(log["records"])
    finally:
        restore()
    recs = log["records"][n0:n1]
    first = log["records"][0]
    pub_t = np.array([t for _, t in log["published"]])
    pub_w = np.array([w for w, _ in log["published"]])
    cons = log["consumed"]
    cons_t = np.maximum.accumulate(np.array([t for _, t in cons]))
    cons_w = np.array([w for w, _ in cons])
    pushed = np.array(log["pushed"])
    rows: dict[str, list[float]] = {
        k: []
        for k in (
            "mediapipe",
            "grabbed",
            "bitmap",
            "to_worker",
            "detect",
            "to_send",
            "ws",
            "pipeline",
            "tick",
            "scene",
            "server",
            "total",
        )  # fmt: skip
    }
    for r in recs:
        t_k = float(r["t"]) - float(first["t"])  # the HandFrame's time: the record's, from the first
        i = int(np.argmin(np.abs(pub_t - t_k))) if len(pub_t) else -1
        if i < 0 or abs(pub_t[i] - t_k) > 1e-6:
            continue
        j = bisect.bisect_left(cons_t.tolist(), t_k - 1e-9)
        if j >= len(cons_w):
            continue
        k = bisect.bisect_left(pushed.tolist(), cons_w[j])
        if k >= len(pushed):
            continue
        cap, sent, recv = float(r["capture_ms"]), float(r["sent_ms"]), float(r["received_ms"])
        rows["mediapipe"].append(sent - cap)
        rows["detect"].append(float(r.get("detect_ms") or float("nan")))
        page = [float(r.get(f) or float("nan")) for f in _PAGE_TIMES]
        rows["bitmap"].append(page[1] - page[0])
        rows["to_worker"].append(page[2] - page[1])
        rows["to_send"].append(sent - page[3])
        rows["grabbed"].append(pushed[k] - float(r.get("grab_ms") or float("nan")))
        rows["ws"].append(recv - sent)
        rows["pipeline"].append(pub_w[i] - recv)
        rows["tick"].append(cons_w[j] - pub_w[i])
        rows["scene"].append(pushed[k] - cons_w[j])
        rows["server"].append(pushed[k] - sent)
        rows["total"].append(pushed[k] - cap)
    out = {k: np.array(v) for k, v in rows.items()}
    out["rate_hz"] = np.array([len(recs) / collect_s])
    out["direct"] = np.array([sum(1 for r in recs if r.get("via") == "worker") / max(len(recs), 1)])
    out["tracked"] = np.array([sum(1 for r in recs if r.get("world") is not None) / max(len(recs), 1)])
    return out


def run() -> list[Row]:
    m = measure()
    base = measure(COLLECT_S / 2, direct=False)
    tot, grab, grab0 = m["total"], m["grabbed"], base["grabbed"]
    if len(tot) == 0 or len(grab0) == 0:
        return [Row("webcam", "camera frame -> scene update: no frame matched", float("nan"), "ms")]
    g50, b50 = float(np.percentile(grab, 50)), float(np.percentile(grab0, 50))
    rows = [
        Row(
            "webcam",
            f"camera frame -> scene update p50, at most (frame taken + one camera frame, {FRAME_MS:.0f} ms;"
            f" {len(grab)} frames)",
            g50 + FRAME_MS,
            "ms",
            g50 / b50,
            f"frame taken -> scene over the page's connection p50 {b50:.0f} ms",
            "p50 < 100 ms",
        ),
        Row(
            "webcam",
            "frame taken from the video -> scene update p50 / p90 (at least the latency)",
            g50,
            "ms",
            baseline=f"p90 {np.percentile(grab, 90):.0f} ms",
        ),
        Row(
            "webcam",
            "  the same, landmarks over the page's connection (no landmark socket)",
            b50,
            "ms",
            baseline=f"p90 {np.percentile(grab0, 90):.0f} ms",
        ),
        Row(
            "webcam",
            "newest video-frame callback's capture -> scene p50 (a loose upper bound: 1-2 callbacks/s)",
            float(np.percentile(tot, 50)),
            "ms",
            baseline=f"p90 {np.percentile(tot, 90):.0f} ms",
        ),
        Row(
            "webcam",
            "landmarks sent -> scene update p50 (everything but MediaPipe)",
            float(np.percentile(m["server"], 50)),
            "ms",
            baseline=f"p90 {np.percentile(m['server'], 90):.0f} ms",
        ),
    ]
    for k, what in (
        ("bitmap", "frame taken -> its bitmap (createImageBitmap of the video)"),
        ("to_worker", "bitmap -> the worker has it"),
        ("detect", "the model on the frame (the worker's HandLandmarker)"),
        ("to_send", "the worker's result -> landmarks sent"),
        ("ws", "sent -> server callback (websocket)"),
        ("pipeline", "callback -> HandFrame (relay, parse, map, retarget, filter)"),
        ("tick", "HandFrame -> control tick"),
        ("scene", "tick -> scene push"),
    ):
        rows.append(Row("webcam", f"{what} p50 / p90", float(np.nanpercentile(m[k], 50)), "ms",
                        baseline=f"p90 {np.nanpercentile(m[k], 90):.1f} ms"))  # fmt: skip
    rows.append(Row("webcam", "frames tracked by the page", float(m["rate_hz"][0]), "1/s",
                    float(m["rate_hz"][0] / base["rate_hz"][0]), f"over the page's connection "
                    f"{base['rate_hz'][0]:.1f}/s", f"{100 * m['tracked'][0]:.0f}% with a hand, "
                    f"{100 * m['direct'][0]:.0f}% sent by the worker"))  # fmt: skip
    return rows


if __name__ == "__main__":
    from bench.common import table

    print(table(run()))
