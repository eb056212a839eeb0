"""The participant's own webcam, tracked in their browser (``static/webcam.js``), as the hand input.

The page runs MediaPipe's HandLandmarker on the CPU in a worker (npm ``@mediapipe/tasks-vision`` and
Google's ``hand_landmarker.task``, installed by ``make setup`` into ``static/vendor/mediapipe-tasks-vision/``
and served by the study server: no CDN) and sends only the 21 landmarks of each frame on the page
channel ``zerog/landmarks``; the video never leaves the browser. Its handedness names the true hand of
the unmirrored image (the stream header says ``"labels": "true"``).

Here one :class:`BrowserWebcam` per participant view relays those records, as NDJSON lines with a
stream header, to a :class:`~app.hand.landmark_socket.LandmarkSocketSource` that the session's run
opens on a free loopback port (``use_input("tcp://127.0.0.1:PORT")``): the same source, parser,
mapping, retargeting, filter and dropouts as the webcam helper's stream, in a session thread or a
session process alike. A record without a hand is a dropout (held, then ``tracked=False``: the hand
fades). Callbacks only enqueue; one relay thread per view does the socket work.

The records reach the server by one of two paths, into the same queue: the page's worker sends them
itself on a :class:`LandmarkChannel` (a small websocket server beside the participant server, same
host, its own port; a per-start random token names the view), or, when that socket cannot open (a
proxy that forwards only the page's port), the page sends them over its viser connection. The worker's
own socket does not wait for the page's main thread: under software WebGL that thread is busy drawing
the scene, and a result waited 67 ms (p50) there for it (``bench/bench_webcam.py``).
"""

from __future__ import annotations

import contextlib
import json
import logging
import queue
import secrets
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import viser

from app.hand.calibration import Calibration, CalibrationError, calibrate
from app.hand.landmarks import LANDMARK_FORMAT, LandmarkConfig, LandmarkParser
from app.hand.observation import DeviceSample
from app.web._client import STATIC_DIR, PageMessage, on_page_message, send_to_page
from app.web._guard import OriginPolicy

__all__ = [
    "BROWSER_WEBCAM",
    "LANDMARKS_CHANNEL",
    "MODULE",
    "STATUS_CHANNEL",
    "VENDOR_DIR",
    "VENDOR_FILES",
    "WEBCAM_CHANNEL",
    "BrowserWebcam",
    "LandmarkChannel",
    "vendor_problem",
]

_log = logging.getLogger(__name__)

#: The spec of the browser's webcam in the experimenter's list of inputs.
BROWSER_WEBCAM = "browser-webcam"
#: The page module (in ``STATIC_DIR``) and its channels (see its header).
MODULE = "webcam.js"
WEBCAM_CHANNEL = "zerog/webcam"
LANDMARKS_CHANNEL = "zerog/landmarks"
STATUS_CHANNEL = "zerog/webcam-status"
#: MediaPipe's tracker for the web and its model (``make setup`` installs them here:
#: ``app/web/client/install_mediapipe.py``), and the page's worker that runs it.
VENDOR_DIR = STATIC_DIR / "vendor" / "mediapipe-tasks-vision"
VENDOR_FILES = (
    "vision_bundle.mjs",
    "wasm/vision_wasm_module_internal.js",
    "wasm/vision_wasm_module_internal.wasm",
    "hand_landmarker.task",
)
WORKER = "webcam_worker.js"
#: The page's landmarks name the true hand (tasks-vision on unmirrored frames), not the selfie label.
PAGE_LANDMARKS = LandmarkConfig(labels="true")
#: The fields of a page record the landmark parser reads (the rest is the page's timing).
_RECORD_FIELDS = ("frame", "t", "handedness", "image", "world")
_MAX_QUEUE = 64
#: The calibration's prompts (under the camera preview and in the panel).
PROMPT_OPEN = "Hold your hand up in front of the camera, open, palm to the screen"
PROMPT_FIST = "Now make a fist and hold it"
_MAX_RECORD_CHARS = 20_000


def vendor_problem(vendor_dir: Path = VENDOR_DIR) -> str | None:
    """None when MediaPipe's browser files are installed, else one line saying what to run."""
    missing = [f for f in VENDOR_FILES if not (vendor_dir / f).is_file()]
    if not missing:
        return None
    return (
        f"the browser webcam needs MediaPipe's hand tracker in {vendor_dir} (missing {missing[0]}"
        + (f" and {len(missing) - 1} more" if len(missing) > 1 else "")
        + "): run make setup"
    )


def free_port(host: str = "127.0.0.1") -> int:
    """A loopback port free right now (the session's landmark source binds it a moment later)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


class LandmarkChannel:
    """The workers' direct path: a websocket server (``ws://host:port/``) for landmark records.

    A connection's first message is ``{"token": T}`` (within ``hello_s``), T from :meth:`register`; its
    later messages are page records (JSON objects, at most ``_MAX_RECORD_CHARS`` each), each handed to
    that token's ``accept`` in the connection's thread (``accept`` only enqueues). A revoked token, a
    wrong one or an origin the participant server would refuse closes the connection. Binds ``host``
    (127.0.0.1 by default, like the participant server); ``port`` 0 picks a free one.
    """

    def __init__(self, host: str, port: int, origins: OriginPolicy, hello_s: float = 5.0) -> None:
        from websockets.sync.server import serve as ws_serve

        self._origins = origins
        self._hello_s = hello_s
        self._accept: dict[str, Callable[[dict[str, Any]], None]] = {}
        self._lock = threading.Lock()
        self._server = ws_serve(self._handle, host, port, max_size=2 * _MAX_RECORD_CHARS, compression=None)
        self.port = int(self._server.socket.getsockname()[1])
        self.stats = {"connections": 0, "refused": 0, "records": 0}
        self._thread = threading.Thread(
            target=self._server.serve_forever, name="landmark channel", daemon=True
        )
        self._thread.start()

    def register(self, accept: Callable[[dict[str, Any]], None]) -> str:
        """A fresh token whose connection's records go to ``accept``."""
        token = secrets.token_urlsafe(16)
        with self._lock:
            self._accept[token] = accept
        return token

    def revoke(self, token: str) -> None:
        """Forget a token: its connection closes at its next record."""
        with self._lock:
            self._accept.pop(token, None)

    def stop(self) -> None:
        self._server.shutdown()
        self._thread.join(2.0)

    def _handle(self, ws: Any) -> None:
        request = getattr(ws, "request", None)
        origin = request.headers.get("Origin") if request is not None else None
        if not self._origins.allows(origin):
            self.stats["refused"] += 1
            ws.close(1008, "origin not allowed")
            return
        try:
            hello = json.loads(ws.recv(timeout=self._hello_s))
            token = str(hello.get("token")) if isinstance(hello, dict) else ""
        except (TimeoutError, ValueError, TypeError):
            token = ""
        except Exception:  # noqa: BLE001 - the socket closed before it said who it is
            return
        with self._lock:
            known = token in self._accept
        if not known:
            self.stats["refused"] += 1
            ws.close(1008, "unknown token")
            return
        self.stats["connections"] += 1
        with contextlib.suppress(Exception):  # the page went away: its connection ends here
            for msg in ws:
                with self._lock:
                    accept = self._accept.get(token)
                if accept is None:
                    ws.close(1000, "webcam stopped")
                    return
                try:
                    rec = json.loads(msg)
                except ValueError:
                    continue
                if isinstance(rec, dict):
                    self.stats["records"] += 1
                    accept(rec)


class BrowserWebcam:
    """One participant page's browser webcam: page records -> the session's landmark socket.

    ``use_input(spec, label)`` is the session's (``WebSession.use_input``); ``notice(text, level)`` goes
    to the experimenter; ``channel``: the workers' direct path (None: records come over the page's
    connection only). ``stats`` counts records received (``direct`` of them on the channel), relayed,
    dropped (queue full, malformed).
    """

    def __init__(
        self,
        client: viser.ClientHandle,
        use_input: Callable[[str, str], str | None],
        notice: Callable[[str, str], None],
        label: str = "Webcam (your browser)",
        channel: LandmarkChannel | None = None,
    ) -> None:
        self.client = client
        self.channel = channel
        self._token: str | None = None
        self._use_input = use_input
        self._notice = notice
        self.label = label
        self.active = False
        self.status: dict[str, Any] = {}
        self.stats = {"received": 0, "direct": 0, "relayed": 0, "dropped": 0}
        self.on_record: Callable[[dict[str, Any]], None] | None = None  # for calibration (relay thread)
        self.calibration: Calibration | None = None
        self._queue: queue.Queue[dict[str, Any] | None] = queue.Queue(maxsize=_MAX_QUEUE)
        self._thread: threading.Thread | None = None
        self._port = 0
        self._lock = threading.Lock()
        self._removers = [
            on_page_message(client, self._on_landmarks, LANDMARKS_CHANNEL),
            on_page_message(client, self._on_status, STATUS_CHANNEL),
        ]

    # ---- from UI threads -----------------------------------------------------------------------------------
    def start(self) -> str | None:
        """Open the session's landmark source and start the page's camera; None, or why not."""
        with self._lock:
            if self.active:
                return None
            port = free_port()
            problem = self._use_input(f"tcp://127.0.0.1:{port}", self.label)
            if problem is not None:
                return problem
            self._port = port
            self._queue = queue.Queue(maxsize=_MAX_QUEUE)
            self._thread = threading.Thread(
                target=self._relay, args=(port, self._queue), name=f"webcam relay :{port}", daemon=True
            )
            self.active = True
            self._thread.start()
            run: dict[str, Any] = {"run": True}
            if self.channel is not None:
                self._token = self.channel.register(self._accept_direct)
                run["direct"] = {"port": self.channel.port, "token": self._token}
        send_to_page(self.client, WEBCAM_CHANNEL, run)
        return None

    def calibrate(
        self,
        report: Callable[[str], None],
        settle_s: float = 1.5,
        window_s: float = 4.0,
        min_frames: int = 3,
        max_s: float = 15.0,
    ) -> None:
        """Run the calibration in its own thread: the open hand, then the fist, each until ``min_frames``
        tracked frames (at least ``window_s``, at most ``max_s``); the result goes to the session's
        landmark source as a stream header. ``report(text)`` gets each prompt and the outcome."""
        if not self.active:
            report("Turn the webcam on first.")
            return
        threading.Thread(
            target=self._calibrate, args=(report, settle_s, window_s, min_frames, max_s),
            name="webcam calibration", daemon=True,
        ).start()  # fmt: skip

    def _collect(self, prompt: str, report: Callable[[str], None], settle_s: float, window_s: float,
                 min_frames: int, max_s: float) -> list[DeviceSample]:  # fmt: skip
        self.caption(prompt)
        report(prompt)
        got: list[dict[str, Any]] = []
        t_start = time.monotonic()
        self.on_record = lambda rec: got.append(rec) if time.monotonic() - t_start >= settle_s else None
        while self.active:
            time.sleep(0.1)
            el = time.monotonic() - t_start - settle_s
            n = sum(1 for r in got if r.get("world") is not None)
            if (el >= window_s and n >= min_frames) or el >= max_s:
                break
        self.on_record = None
        parser = LandmarkParser(PAGE_LANDMARKS, strict=False)
        out = []
        for i, rec in enumerate(list(got)):
            try:
                s = parser.sample({k: rec.get(k) for k in _RECORD_FIELDS}, f"calibration frame {i}")
            except Exception:  # noqa: BLE001 - a malformed page record is not a hand
                s = None
            if s is not None and s.hands:
                out.append(s)
        return out

    def _calibrate(self, report: Callable[[str], None], settle_s: float, window_s: float, min_frames: int,
                   max_s: float) -> None:  # fmt: skip
        try:
            open_hand = self._collect(PROMPT_OPEN, report, settle_s, window_s, min_frames, max_s)
            fist = self._collect(PROMPT_FIST, report, settle_s, window_s, min_frames, max_s)
            cal = calibrate(open_hand, fist)
        except CalibrationError as exc:
            self.caption(str(exc))
            report(str(exc))
            return
        self.calibration = cal
        with contextlib.suppress(queue.Full):
            self._queue.put_nowait({"__header__": {"calibration": cal.as_json()}})
        done = (
            "Calibrated: your hand held so is the hand held out to take the bar; "
            "open it to let go, close it to hold"
        )
        self.caption(done)
        report(done)
        self._notice(
            f"browser webcam calibrated: rest {tuple(round(v, 3) for v in cal.p_device_rest)} m, grab curl "
            f"{cal.grab_curl_open_rad:.2f}..{cal.grab_curl_closed_rad:.2f} rad "
            f"({cal.frames_open}+{cal.frames_fist} frames)",
            "info",
        )

    def caption(self, text: str) -> None:
        """A line under the page's camera preview (calibration prompts)."""
        if self.active:
            send_to_page(self.client, WEBCAM_CHANNEL, {"run": True, "calibrate_text": text})

    def stop(self) -> None:
        """Stop the page's camera and the relay (the session's input is switched by the caller). Quick:
        the relay thread ends on its own (its queue's sentinel), nothing here waits for it."""
        with self._lock:
            if not self.active:
                return
            self.active = False
            q = self._queue
            self._thread = None
            if self.channel is not None and self._token is not None:
                self.channel.revoke(self._token)
            self._token = None
        with contextlib.suppress(Exception):  # the page may be gone
            send_to_page(self.client, WEBCAM_CHANNEL, {"run": False})
        while True:  # make room for the sentinel: what is still queued is not sent anyway
            try:
                q.put_nowait(None)
                break
            except queue.Full:
                with contextlib.suppress(queue.Empty):
                    q.get_nowait()

    def close(self) -> None:
        self.stop()
        for r in self._removers:
            r()

    def _on_status(self, m: PageMessage) -> None:
        if isinstance(m.data, dict):
            self.status = {k: m.data.get(k) for k in ("state", "error", "fps")}
            if m.data.get("state") == "error":
                self._notice(f"the participant's webcam failed: {str(m.data.get('error'))[:120]}", "warning")

    def _on_landmarks(self, m: PageMessage) -> None:
        """One record over the page's connection (viser's event loop: enqueue only)."""
        self._accept(m.data)

    def _accept_direct(self, rec: dict[str, Any]) -> None:
        """One record from the page's worker on the channel (its connection's thread: enqueue only)."""
        if self.active:
            self.stats["direct"] += 1
        self._accept(rec)

    def _accept(self, rec: Any) -> None:
        """Enqueue one record for the relay; the oldest is dropped when the relay lags."""
        if not self.active or not isinstance(rec, dict):
            return
        self.stats["received"] += 1
        rec["received_ms"] = time.time() * 1000.0
        try:
            self._queue.put_nowait(rec)
        except queue.Full:
            self.stats["dropped"] += 1
            with contextlib.suppress(queue.Empty, queue.Full):
                self._queue.get_nowait()
                self._queue.put_nowait(rec)

    # ---- the relay thread ----------------------------------------------------------------------------------
    def _relay(self, port: int, q: queue.Queue[dict[str, Any] | None]) -> None:
        sock: socket.socket | None = None
        size: list[Any] | None = None
        try:
            while True:
                rec = q.get()
                if rec is None:
                    return
                if "__header__" in rec:
                    if sock is not None:
                        sock.sendall(json.dumps(rec["__header__"]).encode() + b"\n")
                    continue
                line = self._line(rec)
                if line is None:
                    continue
                if sock is None:
                    sock = self._connect(port, q)
                    if sock is None:
                        return
                    size = rec.get("size") if isinstance(rec.get("size"), list) else None
                    header = {
                        "format": LANDMARK_FORMAT,
                        "version": 1,
                        "mirrored": False,
                        "labels": PAGE_LANDMARKS.labels,
                        "source": "browser webcam (MediaPipe HandLandmarker for the web)",
                    }
                    if size is not None:
                        header["image_size"] = size
                    sock.sendall(json.dumps(header).encode() + b"\n")
                try:
                    sock.sendall(line)
                except OSError as exc:
                    self._notice(f"browser webcam relay ended: {exc}", "warning")
                    return
                self.stats["relayed"] += 1
                cb = self.on_record
                if cb is not None:
                    cb(rec)
        finally:
            if sock is not None:
                sock.close()

    def _line(self, rec: dict[str, Any]) -> bytes | None:
        out = {k: rec.get(k) for k in _RECORD_FIELDS}
        try:
            text = json.dumps(out, allow_nan=False, separators=(",", ":"))
        except (TypeError, ValueError):
            self.stats["dropped"] += 1
            return None
        if len(text) > _MAX_RECORD_CHARS:
            self.stats["dropped"] += 1
            return None
        return text.encode() + b"\n"

    def _connect(
        self, port: int, q: queue.Queue[dict[str, Any] | None], timeout_s: float = 15.0
    ) -> socket.socket | None:
        """The session's landmark source, once it listens (it opens when the run takes the input)."""
        end = time.monotonic() + timeout_s
        while self.active and time.monotonic() < end:
            try:
                return socket.create_connection(("127.0.0.1", port), timeout=1.0)
            except OSError:
                time.sleep(0.05)
        if self.active:
            self._notice(f"browser webcam: the session's landmark input on port {port} never opened", "error")
        return None
