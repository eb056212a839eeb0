"""Live Leap Motion input: a client of the Leap WebSocket service (``ws://127.0.0.1:6437/v6.json``).

The service sends a version message (``{"serviceVersion": ..., "version": 6}``), then one JSON frame
per tracking frame, the same objects a leapjs-playback recording stores. A background thread
receives them, parses and runs them through the pipeline, and publishes HandFrames; when the
connection drops or cannot be made it retries every ``reconnect_s``. Times are the device's
timestamps relative to the first frame; after a reconnect they continue from the last frame plus the
wall-clock time spent disconnected, and the filter starts a new track.
"""

from __future__ import annotations

import json
import logging
import threading
from urllib.parse import urlparse

from websockets.exceptions import WebSocketException
from websockets.sync.client import ClientConnection, connect

from app.hand.frame import TrackError
from app.hand.leap import LeapFrameParser, is_leap_frame
from app.hand.observation import DeviceSample
from app.hand.pipeline import HandConfig, pipeline_for
from app.hand.source import LiveHandSource, StreamClock

__all__ = ["DEFAULT_LEAP_URL", "LeapWebSocketSource", "check_loopback"]

log = logging.getLogger(__name__)
DEFAULT_LEAP_URL = "ws://127.0.0.1:6437/v6.json"
_LOOPBACK = ("127.0.0.1", "localhost", "::1")


def check_loopback(host: str | None, what: str) -> str:
    """The host if it is a loopback address; hand input never leaves this machine."""
    if host is None or not (host in _LOOPBACK or host.startswith("127.")):
        raise ValueError(f"{what}: host {host!r} is not a loopback address (127.0.0.1, localhost, ::1)")
    return host


class LeapWebSocketSource(LiveHandSource):
    """HandFrames from the Leap WebSocket service, received in a background thread."""

    def __init__(
        self,
        url: str = DEFAULT_LEAP_URL,
        config: HandConfig | None = None,
        reconnect_s: float = 1.0,
        open_timeout_s: float = 2.0,
        max_buffer: int = 4096,
    ) -> None:
        super().__init__(url, max_buffer)
        u = urlparse(url)
        if u.scheme != "ws":
            raise ValueError(f"{url}: Leap WebSocket URL must start with ws://")
        check_loopback(u.hostname, url)
        self.url = url
        self.config = config or HandConfig()
        self.reconnect_s = reconnect_s
        self.open_timeout_s = open_timeout_s
        self.service_info: dict[str, object] = {}
        self.connections = 0
        self.bad_messages = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._ws: ClientConnection | None = None
        self._ws_lock = threading.Lock()
        self._connected = threading.Event()

    @property
    def connected(self) -> bool:
        """True while a WebSocket connection is up."""
        return self._connected.is_set()

    def wait_connected(self, timeout_s: float) -> bool:
        """Block until connected (True) or the timeout passes (False)."""
        return self._connected.wait(timeout_s)

    def open(self) -> None:
        if self._thread is not None:
            return
        super().open()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"leap-ws {self.url}", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        with self._ws_lock:
            ws = self._ws
        if ws is not None:
            ws.close()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        super().close()

    def _run(self) -> None:
        pipeline = pipeline_for("leap", self.config, self.url)
        clock = StreamClock()
        while not self._stop.is_set():
            try:
                ws = connect(self.url, open_timeout=self.open_timeout_s, close_timeout=1.0)
                with ws:
                    with self._ws_lock:
                        self._ws = ws
                    if self._stop.is_set():
                        break
                    self.connections += 1
                    self._connected.set()
                    # As leapjs does: frames also when the app is not focused, no gestures.
                    ws.send(json.dumps({"background": True}))
                    ws.send(json.dumps({"focused": True}))
                    ws.send(json.dumps({"enableGestures": False}))
                    parser = LeapFrameParser(strict=False)
                    if clock.new_connection():
                        pipeline.reset()
                    for n, msg in enumerate(ws):
                        s = self._parse(parser, msg, n)
                        if s is not None:
                            self._publish(pipeline.process(clock.stamp(s)))
            except (OSError, TimeoutError, WebSocketException) as exc:
                log.debug("leap websocket %s: %s", self.url, exc)
            finally:
                self._connected.clear()
                with self._ws_lock:
                    self._ws = None
            self._stop.wait(self.reconnect_s)

    def _parse(self, parser: LeapFrameParser, msg: str | bytes, n: int) -> DeviceSample | None:
        try:
            rec = json.loads(msg)
        except (json.JSONDecodeError, UnicodeDecodeError):
            self.bad_messages += 1
            log.warning("%s: message %d is not JSON, skipped", self.url, n)
            return None
        if not is_leap_frame(rec):
            if isinstance(rec, dict) and "version" in rec:
                self.service_info = dict(rec)
            return None
        try:
            return parser.sample(rec, f"{self.url}: message {n}")
        except TrackError as exc:
            self.bad_messages += 1
            log.warning("%s", exc)
            return None
