"""The browser webcam's server side over viser's real websocket protocol: a protocol client plays the
page module (``static/webcam.js``) and its worker, and sends the real MediaPipe recording's records on
the worker's landmark socket (the server's ``LandmarkChannel``, a real websocket) and on the page
channel. What it checks is what the page receives: the command to start the camera, the hand's scene
nodes (opaque while tracked, faded when the hand is lost), the consent note, and the experimenter's
fallback; and what the landmark socket refuses (a wrong token, a foreign origin, a stopped webcam).
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from webkit import ProtocolClient, enter_code, log_in, placeholder_round_factory, small_study

from app.web import WebApp, serve
from app.web._client import ZerogPageDataMessage
from app.web._webcam import LANDMARKS_CHANNEL, WEBCAM_CHANNEL, vendor_problem

ROOT = Path(__file__).resolve().parents[1]
REC = ROOT / "data" / "recordings" / "landmarks" / "hand-video-mediapipe.json"

needs_vendor = pytest.mark.skipif(vendor_problem() is not None, reason=str(vendor_problem()))


def _serve(tmp_path: Path, sessions: Any = "thread", **participant: Any) -> WebApp:
    return serve(
        small_study(practice_s=600.0, **participant),
        sessions=sessions,
        port=0,
        experimenter_port=0,
        data_root=tmp_path / "studies",
        make_round=placeholder_round_factory(0.4) if sessions == "thread" else None,
        token="webcam-protocol-token",
        track_dir=None,
        browser_webcam=True,
        block=False,
        verbose=False,
    )


@pytest.fixture(params=["thread", "process"])
def app(tmp_path: Path, request: Any) -> Iterator[WebApp]:
    """A server whose sessions run in threads, or in their own processes (``serve``'s default)."""
    web = _serve(tmp_path, request.param)
    yield web
    web.stop()


def test_serve_refuses_the_browser_webcam_without_mediapipe_files(tmp_path: Path) -> None:
    problem = vendor_problem(tmp_path)
    assert problem is not None and "vision_bundle.mjs" in problem and "make setup" in problem
    assert "\n" not in problem


@needs_vendor
def test_the_installed_tracker_is_the_pinned_one() -> None:
    """What ``make setup`` put in the vendor folder is Google's model and the pinned npm package."""
    import hashlib
    import importlib.util

    from app.web._webcam import VENDOR_DIR

    spec = importlib.util.spec_from_file_location(
        "install_mediapipe", ROOT / "app/web/client/install_mediapipe.py"
    )
    assert spec is not None and spec.loader is not None
    inst = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(inst)
    assert inst.installed()
    model = (VENDOR_DIR / "hand_landmarker.task").read_bytes()
    assert hashlib.sha256(model).hexdigest() == inst.MODEL_SHA256 and len(model) == 7_819_105
    package = json.loads((VENDOR_DIR / "package.json").read_text())
    assert (package["name"], package["version"], package["license"]) == (
        inst.PACKAGE,
        inst.VERSION,
        "Apache-2.0",
    )


@needs_vendor
def test_the_consent_text_says_the_video_stays_in_the_browser(tmp_path: Path) -> None:
    web = _serve(tmp_path, onboarding=True)
    c = ProtocolClient(web.participant_url, name="P01")
    try:
        assert enter_code(c, web.manager.create_participant("P01")[1])
        assert c.wait(lambda: "video never leaves your computer" in c.texts(), 10)
    finally:
        c.close()
        web.stop()


def _page_data(c: ProtocolClient, channel: str) -> list[Any]:
    return [
        json.loads(m["payload"])
        for m in list(c.messages)
        if m.get("type") == "ZerogPageDataMessage" and m.get("channel") == channel
    ]


#: The page's tracker (tasks-vision) names the true hand; the recording has the legacy selfie label.
_TRUE_LABEL = {"Left": "Right", "Right": "Left", None: None}


def _runs(c: ProtocolClient) -> list[dict[str, Any]]:
    """The server's commands that start the page's camera."""
    return [d for d in _page_data(c, WEBCAM_CHANNEL) if isinstance(d, dict) and d.get("run") is True]


def _stops(c: ProtocolClient) -> list[dict[str, Any]]:
    return [d for d in _page_data(c, WEBCAM_CHANNEL) if d == {"run": False}]


def _page_records(records: list[dict[str, Any]], t0: float) -> list[str]:
    out = []
    for i, r in enumerate(records):
        rec = {**r, "handedness": _TRUE_LABEL[r.get("handedness")], "t": t0 + i / 30.0, "frame": i}
        rec["size"] = [1280, 720]
        out.append(json.dumps(rec))
    return out


def _send_records(c: ProtocolClient, records: list[dict[str, Any]], t0: float) -> None:
    """Over the page's own connection (the page's fallback when the worker has no socket)."""
    for text in _page_records(records, t0):
        c.send(ZerogPageDataMessage(LANDMARKS_CHANNEL, text))


def _socket(c: ProtocolClient, url: str, origin: str | None = None, token: str | None = None) -> Any:
    """The landmark socket as the page's worker opens it (``direct`` of the start command): its URL on
    the page's host, the page's origin, the token first."""
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    direct = _runs(c)[-1]["direct"]
    host = url.split("//", 1)[1].split(":", 1)[0]
    ws = connect(f"ws://{host}:{direct['port']}/", origin=origin or url, open_timeout=5)  # type: ignore[arg-type]
    with contextlib.suppress(ConnectionClosed):  # a refused origin is closed before it says a word
        ws.send(json.dumps({"token": direct["token"] if token is None else token}))
    return ws


def _closed_by_server(ws: Any, timeout_s: float = 5.0) -> int | None:
    """The close code the server sent (None: still open after ``timeout_s``)."""
    from websockets.exceptions import ConnectionClosed

    try:
        ws.recv(timeout=timeout_s)
    except ConnectionClosed as exc:
        return exc.rcvd.code if exc.rcvd is not None else -1
    except TimeoutError:
        return None
    return None


@needs_vendor
def test_webcam_records_drive_the_hand_and_the_experimenter_falls_back_to_the_mouse(app: WebApp) -> None:
    records = json.loads(REC.read_text())["frames"]
    code = app.manager.create_participant("P01")[1]
    c = ProtocolClient(app.participant_url, name="P01")
    x = ProtocolClient(app.experimenter_url, name="dashboard")
    try:
        assert enter_code(c, code)
        assert c.wait(lambda: c.find_gui(label="Use this input") is not None, 10)
        hand = [f"/world/{b.name}" for b in app.manager.visuals.batches if b.hand]
        assert c.wait(lambda: all(n in c.scene for n in hand), 10)
        kind = c.find_gui(label="Input")
        assert kind is not None and "Webcam (your browser)" in c.gui[kind]["props"]["options"]
        assert c.gui[kind]["value"] == "Mouse"  # the mouse stays the default
        c.set_gui(kind, "Webcam (your browser)")
        c.click(c.find_gui(label="Use this input"))  # type: ignore[arg-type]
        assert c.wait(lambda: bool(_runs(c)), 10)  # the page's camera starts
        assert c.wait(lambda: "Using: Webcam (your browser)" in c.texts(), 5)
        assert c.wait(lambda: c.find_gui(label="Calibrate my hand") is not None, 5)

        def poses() -> np.ndarray:
            return np.array([np.asarray(c.scene[n]["props"].get("batched_positions"), float).ravel()[:3]
                             for n in hand[:1]])  # fmt: skip

        before = poses()
        # the page's worker sends the real hand, 5 s of it, on its landmark socket
        ws = _socket(c, app.participant_url)
        for text in _page_records(records[:150], 100.0):
            ws.send(text)
        assert c.wait(lambda: float(np.abs(poses() - before).max()) > 0.01, 15), (before, poses())
        # the socket refuses a wrong token and a page of another origin
        assert _closed_by_server(_socket(c, app.participant_url, token="not-the-token")) == 1008
        assert _closed_by_server(_socket(c, app.participant_url, origin="http://evil.example:8080")) == 1008
        assert all(c.scene[n]["props"].get("opacity") is None for n in hand)  # tracked: opaque
        # the hand leaves the camera: held, then untracked, and the page draws it faded
        lost = [{"handedness": None, "image": None, "world": None}] * 30
        _send_records(c, lost, 106.0)
        assert c.wait(lambda: all(c.scene[n]["props"].get("opacity") == pytest.approx(0.3) for n in hand), 10)

        # a reload: the new page finds the session by its code and its camera starts again
        storage = dict(c.storage)
        c.close()
        c = ProtocolClient(app.participant_url, storage=storage, name="P01 again")
        assert c.wait(lambda: bool(_runs(c)), 15)
        assert c.wait(lambda: all(n in c.scene for n in hand), 10)
        # the experimenter's fallback: the page's camera stops, the mouse controls come back
        assert log_in(x, app.token)
        assert x.wait(lambda: "P01" in x.texts(), 10)  # the dashboard chose the running session
        x.click(x.find_gui(label="Hand input: back to the mouse"))  # type: ignore[arg-type]
        assert c.wait(lambda: bool(_stops(c)), 10)
        ws.send(_page_records(records[:1], 200.0)[0])  # the stopped webcam's socket closes
        assert _closed_by_server(ws) == 1000
        assert c.wait(lambda: all(c.scene[n]["props"].get("opacity") is None for n in hand), 10)
        assert any("back to the mouse" in t for _w, _l, t in app.manager.notices)
    finally:
        c.close()
        x.close()
