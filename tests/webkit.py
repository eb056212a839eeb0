"""The web test kit (tests and benchmarks only): a viser websocket protocol client, a placeholder round.

``ProtocolClient`` speaks viser 1.1.1's wire protocol without a browser: subprotocol
``viser-v<version>``; server frames are two little-endian uint64 sizes (msgpack, compressed), the
zstd-compressed msgpack ``{"messages": [...], "binaryBufferLengths": [...]}``, then the binary
buffers (numpy arrays) 8-byte aligned; client messages are ``msgspec.msgpack.encode`` of a viser
message's ``as_serializable_dict()``. It answers localStorage reads from its own ``storage`` dict
(a browser's localStorage that survives "reloads": pass the same dict to the next client), keeps
the GUI elements and scene nodes it was sent, and every raw payload for leak checks.

``PlaceholderRound`` is NOT the study's round: it stands in for the RoundRunner where a test needs
rounds that end quickly. It runs the free-hand scene for ``duration_s`` and reports success.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from typing import Any

import msgspec
import numpy as np
import viser
import viser._messages as vm
import zstandard
from websockets.sync.client import connect
from websockets.typing import Subprotocol

from app.hand.frame import HandFrame
from app.handover.config import HandoverConfig
from app.session import Activity, PracticeActivity, RoundFactory
from app.sim.world import World
from study.recorder import RoundRecorder

__all__ = [
    "RENDER_COUNTER_JS",
    "PlaceholderRound",
    "ProtocolClient",
    "pixel_counts",
    "placeholder_round_factory",
    "rendered_frames",
    "scene_complete",
    "wait_until",
]


#: An init script (Playwright ``add_init_script``) that counts the frames the page renders: the
#: browser frames (requestAnimationFrame ticks) in which WebGL drew anything. viser renders on demand
#: (only when the scene changed), so a page whose scene moves every frame renders as fast as it can:
#: this count per second is its frame rate. An instrument for benchmarks; tests do not time things.
RENDER_COUNTER_JS = """(() => {
  const s = { frames: 0 };
  window.__zerogRender = s;
  let drew = false;
  for (const C of [window.WebGL2RenderingContext, window.WebGLRenderingContext]) {
    if (!C) continue;
    for (const fn of ["drawElements", "drawArrays", "drawElementsInstanced", "drawArraysInstanced"]) {
      const orig = C.prototype[fn];
      if (!orig) continue;
      C.prototype[fn] = function (...a) { drew = true; return orig.apply(this, a); };
    }
  }
  const tick = () => { if (drew) { s.frames += 1; drew = false; } requestAnimationFrame(tick); };
  requestAnimationFrame(tick);
})();"""


def rendered_frames(page: Any) -> tuple[int, float]:
    """(frames rendered so far, the page's clock in s) of a page with RENDER_COUNTER_JS."""
    r = page.evaluate("() => [window.__zerogRender ? window.__zerogRender.frames : -1, performance.now()]")
    return int(r[0]), float(r[1]) / 1e3


#: The part of a 1280x720 participant page that only the 3D view covers: left of the control panel,
#: below viser's "software WebGL" notice (x0, y0, x1, y1 in pixels).
SCENE_REGION = (0, 160, 900, 720)


def pixel_counts(png: bytes, region: tuple[int, int, int, int] = SCENE_REGION) -> dict[str, int]:
    """How many pixels of a screenshot's ``region`` fall into each of the palette's pixel classes
    (``app.sim.palette.PIXELS``: bar, signal_ready, signal_failure, skin), plus ``background``: the
    canvas's own white, where nothing is drawn yet."""
    import io

    from PIL import Image

    from app.sim.palette import PIXELS

    x0, y0, x1, y1 = region
    im = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))[y0:y1, x0:x1]
    out = {name: int(c.mask(im).sum()) for name, c in PIXELS.items()}
    out["background"] = int((im.min(axis=2) >= 250).sum())
    out["total"] = int(im.shape[0] * im.shape[1])
    return out


def scene_complete(png: bytes) -> bool:
    """Whether a screenshot of the participant's page shows a complete scene: the surroundings drawn
    everywhere (at most 1 % of the view still the canvas's white) and the bar in view."""
    c = pixel_counts(png)
    return c["background"] <= 0.01 * c["total"] and c["bar"] >= 200


def wait_until(predicate: Callable[[], Any], timeout_s: float, poll_s: float = 0.01) -> bool:
    """Poll ``predicate()`` until it is truthy or ``timeout_s`` (s) passes; returns its last truth."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(poll_s)
    return bool(predicate())


def decode_frame(frame: bytes) -> tuple[dict[str, Any], bytes, list[bytes]]:
    """One server frame -> (decoded msgpack with binary placeholders resolved, msgpack bytes, buffers)."""
    n_raw = int.from_bytes(frame[0:8], "little")
    n_comp = int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16 : 16 + n_comp], max_output_size=n_raw)
    payload = msgspec.msgpack.decode(inner)
    buffers: list[bytes] = []
    offset = 16 + n_comp
    for length in payload.get("binaryBufferLengths", ()):
        offset += (8 - offset % 8) % 8
        buffers.append(frame[offset : offset + length])
        offset += length

    def resolve(obj: Any) -> Any:
        if isinstance(obj, dict):
            if "__binary_index" in obj and "dtype" in obj:
                return np.frombuffer(buffers[obj["__binary_index"]], dtype=np.dtype(obj["dtype"]))
            return {k: resolve(v) for k, v in obj.items()}
        if isinstance(obj, list):
            return [resolve(v) for v in obj]
        return obj

    return resolve(payload), inner, buffers


def _markdown(el: dict[str, Any]) -> str:
    props = el["props"]
    return str(props.get("_markdown", props.get("content", "")))


class ProtocolClient:
    """A headless viser client (module docstring). ``url``: ``http://host:port`` or ``ws://host:port``."""

    def __init__(
        self, url: str, storage: dict[str, str] | None = None, name: str = "client", origin: str | None = None
    ) -> None:
        ws_url = url.replace("http://", "ws://")
        self.name = name
        self.storage = storage if storage is not None else {}
        self._ws = connect(
            ws_url,
            subprotocols=[Subprotocol(f"viser-v{viser.__version__}")],
            max_size=None,
            open_timeout=10,
            origin=origin,  # type: ignore[arg-type]  # a browser page sends its own; None: not a browser
        )
        self._cond = threading.Condition()
        self.messages: list[dict[str, Any]] = []
        self.raw: list[bytes] = []  # msgpack payloads and binary buffers of every frame
        self.gui: dict[str, dict[str, Any]] = {}
        self.scene: dict[str, dict[str, Any]] = {}
        self.modals: dict[str, str] = {}
        self.notifications: list[dict[str, Any]] = []
        #: (receive time (perf_counter s), node name, updates) of every SceneNodeUpdateMessage
        self.scene_updates: list[tuple[float, str, dict[str, Any]]] = []
        #: (receive time, node name, owner) of updates no node of that owner took (the browser drops them)
        self.dropped_updates: list[tuple[float, str, str]] = []
        self.frames = 0
        self.closed = False
        self._listeners: list[Callable[[float, dict[str, Any]], None]] = []
        self._reader = threading.Thread(target=self._read, name=f"{name}-reader", daemon=True)
        self._reader.start()
        self.send(
            vm.ViewerCameraMessage(
                wxyz=(1.0, 0.0, 0.0, 0.0),
                position=(3.0, 3.0, 3.0),
                fov=1.2,
                near=0.01,
                far=100.0,
                image_height=720,
                image_width=1280,
                look_at=(0.0, 0.0, 0.0),
                up_direction=(0.0, 0.0, 1.0),
            )
        )

    # ---- sending ----------------------------------------------------------------------------------------
    def send(self, msg: Any) -> None:
        self._ws.send(msgspec.msgpack.encode(msg.as_serializable_dict()))

    def send_raw(self, data: bytes | str) -> None:
        """Send anything (malformed-input tests)."""
        self._ws.send(data)

    def set_gui(self, uuid: str, value: Any) -> None:
        self.send(vm.GuiUpdateMessage(uuid=uuid, updates={"value": value}))

    def click(self, uuid: str) -> None:
        self.send(vm.GuiUpdateMessage(uuid=uuid, updates={"value": True}))

    def move_transform(self, name: str, position: Any, wxyz: Any) -> None:
        """What the browser sends while the participant drags a transform control."""
        owner = str(self.scene.get(name, {}).get("owner", ""))
        self.send(
            vm.TransformControlsUpdateMessage(
                name=name,
                wxyz=tuple(float(v) for v in wxyz),  # type: ignore[arg-type]
                position=tuple(float(v) for v in position),  # type: ignore[arg-type]
                owner=owner,
            )
        )

    def drag_event(self, name: str, phase: str, grab: Any, to: Any, modifier: str | None = None) -> None:
        """One drag message as the browser sends it: ``grab`` the grabbed world point, ``to`` the pointer
        on the drag plane (m, world)."""
        owner = str(self.scene.get(name, {}).get("owner", ""))
        self.send(
            vm.SceneNodeDragMessage(
                phase=phase,  # type: ignore[arg-type]
                name=name,
                instance_index=None,
                start_position=tuple(float(v) for v in grab),  # type: ignore[arg-type]
                start_screen_pos=(0.0, 0.0),
                end_position=tuple(float(v) for v in to),  # type: ignore[arg-type]
                end_screen_pos=(0.0, 0.0),
                button="left",
                modifier=modifier,  # type: ignore[arg-type]
                owner=owner,
            )
        )

    def drag(self, name: str, grab: Any, to: Any, modifier: str | None = None) -> None:
        """A whole drag of scene node ``name`` from ``grab`` to ``to``: start, one update, end."""
        for phase, end in (("start", grab), ("update", to), ("end", to)):
            self.drag_event(name, phase, grab, end, modifier)

    def drag_hand(self, p_from: Any, p_to: Any) -> None:
        """Drag the participant's hand (its halo) from ``p_from`` to ``p_to`` (m, world)."""
        self.drag("/input/halo", p_from, p_to)

    def close(self) -> None:
        self.closed = True
        try:
            self._ws.close()
        finally:
            self._reader.join(2.0)

    # ---- receiving ---------------------------------------------------------------------------------------
    def on_message(self, cb: Callable[[float, dict[str, Any]], None]) -> None:
        """Call ``cb(receive_time_s, message)`` from the reader thread for every later message."""
        self._listeners.append(cb)

    def _read(self) -> None:
        while True:
            try:
                frame = self._ws.recv()
            except Exception:  # noqa: BLE001 - closed either way
                with self._cond:
                    self.closed = True
                    self._cond.notify_all()
                return
            t = time.perf_counter()
            if not isinstance(frame, bytes):
                continue
            payload, inner, buffers = decode_frame(frame)
            replies = []
            with self._cond:
                self.frames += 1
                self.raw.append(inner)
                self.raw.extend(buffers)
                for m in payload.get("messages", ()):
                    self.messages.append(m)
                    reply = self._apply(t, m)
                    if reply is not None:
                        replies.append(reply)
                self._cond.notify_all()
            for m in payload.get("messages", ()):
                for cb in self._listeners:
                    cb(t, m)
            for reply in replies:
                with contextlib.suppress(Exception):  # closed meanwhile
                    self.send(reply)

    def _apply(self, t: float, m: dict[str, Any]) -> Any:
        typ = m.get("type", "")
        if typ == "LocalStorageGetItemRequestMessage":
            return vm.LocalStorageGetItemResponseMessage(
                value=self.storage.get(m["key"]), error=None, request_uuid=m["request_uuid"]
            )
        if typ == "LocalStorageSetItemMessage":
            self.storage[m["key"]] = m["value"]
        elif typ == "LocalStorageRemoveItemMessage":
            self.storage.pop(m["key"], None)
        elif typ == "GuiModalMessage":
            self.modals[m["uuid"]] = m["title"]
        elif typ == "GuiCloseModalMessage":
            self.modals.pop(m["uuid"], None)
        elif typ == "GuiRemoveMessage":
            self.gui.pop(m["uuid"], None)
        elif typ == "GuiUpdateMessage":
            el = self.gui.get(m["uuid"])
            if el is not None:
                for k, v in m["updates"].items():
                    if k == "value":
                        el["value"] = v
                    else:
                        el["props"][k] = v
        elif typ == "NotificationShowMessage":
            self.notifications.append(m["props"])
        elif typ == "SceneNodeUpdateMessage":
            node = self.scene.get(m["name"])
            # as the browser does: nodes are keyed by (owner, name); an update of another owner is dropped
            if node is not None and node.get("owner", "") == m.get("owner", ""):
                node["props"].update(m["updates"])
                self.scene_updates.append((t, m["name"], m["updates"]))
            else:
                self.dropped_updates.append((t, m["name"], m.get("owner", "")))
        elif typ == "RemoveSceneNodeMessage":
            self.scene.pop(m["name"], None)
        elif typ.startswith("Gui") and "uuid" in m and isinstance(m.get("props"), dict):
            self.gui[m["uuid"]] = {"type": typ, "props": dict(m["props"]), "value": m.get("value")}
        elif "name" in m and isinstance(m.get("props"), dict):
            self.scene[m["name"]] = {"type": typ, "props": dict(m["props"]), "owner": m.get("owner", "")}
        return None

    # ---- queries ------------------------------------------------------------------------------------
    def wait(self, predicate: Callable[[], Any], timeout_s: float = 10.0) -> bool:
        """Wait until ``predicate()`` (evaluated under the client's lock) is truthy."""
        end = time.monotonic() + timeout_s
        with self._cond:
            while not predicate():
                left = end - time.monotonic()
                if left <= 0 or self.closed:
                    return bool(predicate())
                self._cond.wait(min(left, 0.05))
            return True

    def find_gui(
        self, label: str | None = None, type_: str | None = None, contains: str | None = None
    ) -> str | None:
        """The uuid of the newest GUI element matching label / message type / markdown content."""
        with self._cond:
            for uuid, el in reversed(list(self.gui.items())):
                props = el["props"]
                if label is not None and props.get("label") != label:
                    continue
                if type_ is not None and el["type"] != type_:
                    continue
                if contains is not None and contains not in _markdown(el):
                    continue
                return uuid
        return None

    def texts(self) -> str:
        """All markdown content currently shown, joined (for assertions on what the user reads)."""
        with self._cond:
            return "\n".join(_markdown(el) for el in self.gui.values() if el["type"] == "GuiMarkdownMessage")

    def raw_contains(self, needle: str) -> bool:
        """Whether any received payload contains ``needle`` (case-insensitive, UTF-8)."""
        n = needle.lower().encode()
        with self._cond:
            return any(n in chunk.lower() for chunk in self.raw)


class PlaceholderRound:
    """FOR TESTS ONLY (module docstring): the free-hand scene for ``duration_s`` of simulated time.

    ``cue``: what it asks the participant to do (a key of the study's instructions).
    """

    def __init__(
        self,
        world: World,
        task: str,
        behavior: str,
        recorder: RoundRecorder,
        duration_s: float = 1.0,
        control_dt_s: float = 0.01,
        cue: str = "offer",
    ) -> None:
        self.world = world
        self.control_dt_s = control_dt_s
        self.task, self.behavior = task, behavior
        self.recorder = recorder
        self.recorder_path = recorder.path
        self._inner = PracticeActivity(world, duration_s, control_dt_s, phase="transfer", cue=cue)
        self._aborted: str | None = None
        self.ticks = 0

    def tick(self, hand: HandFrame | None) -> None:
        """The free-hand scene; the signal light is on ("ready") through the middle of the round."""
        frac = self._inner.t_s / max(self._inner.practice_s, 1e-9)
        want = "ready" if 0.3 <= frac < 0.7 and self._aborted is None else None
        if self.world.signal != want:
            self.world.set_signal(want)
        self._inner.tick(hand)
        self.ticks += 1

    @property
    def finished(self) -> bool:
        return self._inner.finished

    def status(self) -> dict[str, Any]:
        st = self._inner.status()
        frac = self._inner.t_s / max(self._inner.practice_s, 1e-9)
        st["phase"] = "approach" if frac < 0.3 else ("transfer" if frac < 0.7 else "retraction")
        st["state"] = "placeholder"
        return st

    def abort(self, reason: str) -> None:
        self._aborted = reason
        self._inner.abort(reason)

    def result(self) -> dict[str, Any] | None:
        if not self.finished:
            return None
        return {
            "success": self._aborted is None,
            "reason": self._aborted,
            "failed_attempts": 0,
            "duration_s": self._inner.t_s,
            "placeholder": True,
        }


def placeholder_round_factory(duration_s: float = 1.0, cue: str = "offer") -> RoundFactory:
    """FOR TESTS ONLY: a RoundFactory of PlaceholderRounds of ``duration_s`` simulated seconds."""

    def make_round(
        world: World,
        task: str,
        behaviour: str,
        cfg: HandoverConfig,
        recorder: RoundRecorder,
        hand_start: tuple[np.ndarray, np.ndarray],
    ) -> Activity:
        return PlaceholderRound(
            world, task, behaviour, recorder, duration_s, control_dt_s=cfg.control_dt_s, cue=cue
        )

    return make_round  # type: ignore[return-value]


# ---- app-level helpers -------------------------------------------------------------------------------


def small_study(name: str = "webtest", practice_s: float = 0.5, **participant: Any) -> Any:
    """A 2-round study (one task, both behaviours, blocked) with a short practice (s); no onboarding,
    no demographics, no outcome screen, assisted cues unless ``participant`` settings say otherwise."""
    from study.config import ParticipantSettings, StudyConfig

    settings = {
        "onboarding": False,
        "demographics": False,
        "feedback": False,
        "cues": "assisted",
        **participant,
    }
    return StudyConfig(
        participant=ParticipantSettings(**settings),
        name=name,
        tasks=("r2h",),
        behaviours=("rigid", "compliant"),
        scheme="blocked",
        questionnaire="handover.toml",
        seed=7,
        repetitions=1,
        practice_s=practice_s,
    )


def enter_code(client: ProtocolClient, code: str, timeout_s: float = 10.0) -> bool:
    """Type ``code`` into the entry form and press Start; True once the first-person scene arrives."""
    if not client.wait(
        lambda: (
            client.find_gui(label="Participant code") is not None
            and client.find_gui(label="Start", type_="GuiButtonMessage") is not None
        ),
        timeout_s,
    ):
        return False
    uuid = client.find_gui(label="Participant code")
    assert uuid is not None
    client.set_gui(uuid, code)
    button = client.find_gui(label="Start", type_="GuiButtonMessage")
    assert button is not None
    # The text update and the click travel in order on one websocket, so the click sees the code.
    client.click(button)
    return client.wait(
        lambda: "/input/halo" in client.scene and client.find_gui(label="Use this input") is not None,
        timeout_s,
    )


def answer_questionnaire(client: ProtocolClient, values: dict[int, int], submit: bool = True) -> None:
    """Press ``values`` ({statement number 1..n: scale value}) in the open questionnaire, then submit."""
    last = max(values)
    client.wait(lambda: client.find_gui(label=f"Statement {last}") is not None, 10.0)
    for i, v in values.items():
        uuid = client.find_gui(label=f"Statement {i}")
        assert uuid is not None, f"no rating row {i}"
        client.set_gui(uuid, str(v))
    if submit:
        button = client.find_gui(label="Submit")
        assert button is not None
        client.click(button)


def log_in(client: ProtocolClient, token: str, timeout_s: float = 10.0) -> bool:
    """Enter ``token`` in the experimenter's login form; True once the dashboard arrived."""
    if not client.wait(lambda: client.find_gui(label="Log in") is not None, timeout_s):
        return False
    client.set_gui(client.find_gui(label="Token"), token)  # type: ignore[arg-type]
    client.click(client.find_gui(label="Log in"))  # type: ignore[arg-type]
    return client.wait(
        lambda: (
            client.find_gui(label="End session") is not None
            and client.find_gui(label="Create participant") is not None
        ),
        3.0,
    )


def serve_webcam_study(
    name: str, data_root: Any, token: str, practice_s: float = 3600.0, **serve_kw: Any
) -> Any:
    """``serve`` a ``small_study`` that offers the participant's browser webcam (sessions as threads,
    free ports, no tracks), not blocking; ``serve_kw`` adds to or overrides those settings."""
    from app.web import serve

    kw: dict[str, Any] = {
        "sessions": "thread",
        "port": 0,
        "experimenter_port": 0,
        "data_root": data_root,
        "token": token,
        "track_dir": None,
        "browser_webcam": True,
        "block": False,
        "verbose": False,
    }
    return serve(small_study(name, practice_s=practice_s), **{**kw, **serve_kw})


def launch_with_camera(playwright: Any, camera: Any) -> Any:
    """Headless Chromium whose webcam plays ``camera`` (an MJPEG or Y4M file), permission granted."""
    from conftest import CHROMIUM, CHROMIUM_ARGS

    return playwright.chromium.launch(
        executable_path=str(CHROMIUM),
        headless=True,
        args=[
            *CHROMIUM_ARGS,
            "--use-fake-device-for-media-stream",
            "--use-fake-ui-for-media-stream",
            f"--use-file-for-fake-video-capture={camera}",
        ],
    )


def _field(page: Any, label: str) -> Any:
    from conftest import BrowserKit

    return BrowserKit.field(page, label)


def choose_input(page: Any, name: str) -> None:
    """Open the panel's "Hand input" folder, pick ``name`` in its dropdown, press "Use this input"."""
    folder = page.get_by_text("Hand input", exact=True)
    if page.get_by_role("button", name="Use this input").count() == 0 or not (
        page.get_by_role("button", name="Use this input").first.is_visible()
    ):
        folder.first.click(force=True)
    _field(page, "Input").click(force=True)
    page.get_by_role("option", name=name).click(force=True)
    page.wait_for_timeout(400)  # the choice reaches Python before the click does
    page.get_by_role("button", name="Use this input").click(force=True)


def webcam_page(browser: Any, app: Any, code: str, viewport: dict[str, int]) -> Any:
    """A participant page of ``app`` in ``browser`` (see ``launch_with_camera``): the code entered, the
    practice on, "Webcam (your browser)" chosen in the panel, the view shrunk (software WebGL: the
    smaller the view, the more CPU for MediaPipe) and the hand tracked. Returns the page."""
    from conftest import TINY, BrowserKit

    page = browser.new_context(viewport=viewport).new_page()
    BrowserKit.enter_code(page, app.participant_url, code)
    page.get_by_text("time left").first.wait_for(timeout=30000)
    choose_input(page, "Webcam (your browser)")
    page.set_viewport_size(TINY)
    page.get_by_text("Hand tracked").wait_for(timeout=180000)
    return page


@contextlib.contextmanager
def webcam_session(name: str, data_root: Any, token: str, camera: Any, **serve_kw: Any) -> Any:
    """A webcam study served (``serve_webcam_study``, ``serve_kw`` added) and one participant's page on
    it in a Chromium whose camera plays ``camera``, tracked (``webcam_page``, 480x270 shrunk): yields
    the page; closes the browser and stops the server after."""
    from playwright.sync_api import sync_playwright

    app = serve_webcam_study(name, data_root, token, **serve_kw)
    try:
        code = app.manager.create_participant("P01")[1]
        with sync_playwright() as p:
            browser = launch_with_camera(p, camera)
            try:
                yield webcam_page(browser, app, code, {"width": 480, "height": 270})
            finally:
                browser.close()
    finally:
        app.stop()
