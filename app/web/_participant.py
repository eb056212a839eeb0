"""The participant server: code entry, one :class:`~app.web._page.ParticipantView` per attached page,
the choice of hand input.

Everything a participant client sees is client-scoped (``client.scene``, ``client.gui``): nothing of
another participant's session ever reaches it. Callbacks only enqueue (commands, gizmo pushes, queued
answers); the server's one scene worker refreshes every view (``ParticipantApp.update``). A reload
finds its session again by the code the browser remembers (localStorage).
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import viser

from app.sim.visuals import SceneVisuals
from app.web._client import PageOptions, connection_info, drop_connection, on_key, on_wheel
from app.web._guard import AttemptLimiter, OriginPolicy
from app.web._page import EyeCamera, ParticipantView, participant_text
from app.web._session import JoinError, SessionManager, WebSession
from app.web._webcam import BROWSER_WEBCAM, BrowserWebcam, LandmarkChannel
from study.codes import CodeError, normalize
from study.config import ParticipantSettings
from study.demographics import load_demographics
from study.texts import StudyTexts

__all__ = ["CODE_STORAGE_KEY", "EyeCamera", "ParticipantApp", "participant_text"]

#: localStorage key under which the browser remembers the participant's code (resume after reload).
CODE_STORAGE_KEY = "zerog-handover.participant-code"
#: The spec of the browser's own mouse controls in the list of inputs.
MOUSE = "mouse"
#: The browser webcam's name in the list of inputs, and the hand input's label while it drives the hand.
WEBCAM_LABEL = "Webcam (your browser)"
#: The keys the page forwards to the server (the rest stay the browser's).
KEYS: tuple[str, ...] = (
    "Space",
    "KeyW",
    "KeyS",
    "ArrowUp",
    "ArrowDown",
    "Enter",
    "NumpadEnter",
    *(f"Digit{i}" for i in range(1, 10)),
)


#: The participant's page: the camera locked at the eye, no viser menus, the hand's keys and the wheel.
PARTICIPANT_PAGE_INPUT = PageOptions(lock_camera=True, hide_chrome=True, keys=KEYS, wheel=True)


def eye_camera(visuals: SceneVisuals, name: str = "participant_eye", distance_m: float = 0.6) -> EyeCamera:
    """The participant's eye: the scene's camera, looking where it points (``distance_m`` ahead)."""
    cam = visuals.cameras[name]
    p, f = np.asarray(cam.p_world, dtype=float), np.asarray(cam.forward, dtype=float)
    look = p + distance_m * f / np.linalg.norm(f)
    return EyeCamera(
        position=cam.p_world,
        look_at=(float(look[0]), float(look[1]), float(look[2])),
        up=cam.up,
        fov_rad=cam.fov_rad,
    )


class _EntryForm:
    """Code entry: the only thing a new participant client sees."""

    def __init__(self, app: ParticipantApp, client: viser.ClientHandle) -> None:
        gui = client.gui
        self.client = client
        self.md = gui.add_markdown(
            "## Welcome\nPlease enter the participant code you received from the experimenter "
            "(like `7KQ2-M9XD-4TRA-C5`)."
        )
        self.code = gui.add_text("Participant code", "")
        self.button = gui.add_button("Start", color="green", icon=viser.Icon.PLAYER_PLAY)
        self.error = gui.add_markdown("")
        self.button.on_click(
            lambda e: app.join(client, self.code.value) if e.client_id == client.client_id else None
        )

    def remove(self) -> None:
        for h in (self.md, self.code, self.button, self.error):
            h.remove()


class ParticipantApp:
    """The participant server's callbacks and views (module docstring)."""

    def __init__(
        self,
        server: viser.ViserServer,
        manager: SessionManager,
        visuals: SceneVisuals,
        eye: EyeCamera,
        texts: StudyTexts,
        settings: ParticipantSettings,
        inputs: dict[str, str] | None = None,
        storage_timeout_s: float = 1.5,
        origins: OriginPolicy | None = None,
        limiter: AttemptLimiter | None = None,
        landmarks: LandmarkChannel | None = None,
    ) -> None:
        self.server = server
        #: the browser webcams' direct path from the page's worker (None: over the page's connection)
        self.landmarks = landmarks
        self.manager = manager
        self.visuals = visuals
        self.eye = eye
        self.texts = texts
        self.settings = settings
        self.demographics = load_demographics() if settings.demographics else None
        self.inputs = inputs or {"Mouse": MOUSE}
        self.storage_timeout_s = storage_timeout_s
        self.views: dict[int, ParticipantView] = {}
        #: the browser webcam relay of each page that turned it on (client id -> relay)
        self.webcams: dict[int, BrowserWebcam] = {}
        self.drafts: dict[str, dict[str, int]] = {}
        self._forms: dict[int, _EntryForm] = {}
        #: clients waiting to take over a session another page shows: client id -> (session, since s)
        self.pending: dict[int, tuple[WebSession, float]] = {}
        self.origins = origins
        self.limiter = limiter or AttemptLimiter()
        self._next_sweep = 0.0
        self._lock = threading.Lock()
        ic = server.initial_camera
        ic.position, ic.look_at, ic.up, ic.fov = eye.position, eye.look_at, eye.up, eye.fov_rad
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)

    @property
    def offers_browser_webcam(self) -> bool:
        """True where the experimenter offers the participant's own webcam (tracked in the browser)."""
        return BROWSER_WEBCAM in self.inputs.values()

    def set_eye_camera(self, client: viser.ClientHandle) -> None:
        """Put the page's camera at the participant's eye (its view is locked there)."""
        cam = client.camera
        cam.fov = self.eye.fov_rad
        cam.up_direction = self.eye.up
        cam.position = self.eye.position
        cam.look_at = self.eye.look_at

    def _on_connect(self, client: viser.ClientHandle) -> None:
        info = connection_info(client)
        if self.origins is not None and info is not None and not self.origins.allows(info.origin):
            self.manager.notice(f"participant page from a foreign origin {info.origin!r} refused", "warning")
            drop_connection(client, "origin not allowed")
            return
        self.set_eye_camera(client)
        cid = client.client_id
        on_key(client, lambda e: self._route(cid, lambda v: v.on_key(e.code, e.down, e.repeat)))
        on_wheel(client, lambda e: self._route(cid, lambda v: v.on_wheel(e.notches)))
        form = _EntryForm(self, client)
        with self._lock:
            self._forms[client.client_id] = form
        try:
            code = client.local_storage.get_item(CODE_STORAGE_KEY, timeout=self.storage_timeout_s)
        except (RuntimeError, TimeoutError):
            code = None
        if code:
            self.join(client, code, remembered=True)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            view = self.views.pop(client.client_id, None)
            webcam = self.webcams.pop(client.client_id, None)
            self._forms.pop(client.client_id, None)
            self.pending.pop(client.client_id, None)
        if webcam is not None:
            webcam.close()
        if view is not None:
            view.closed = True
            view.session.detach(client.client_id)
            self.manager.notice(
                f"{view.session.id}: participant client {client.client_id} disconnected", "warning"
            )

    def view_of(self, client_id: int) -> ParticipantView | None:
        with self._lock:
            return self.views.get(client_id)

    def _route(self, client_id: int, act: Any) -> None:
        """A key or wheel event of a client to its view, if it has joined a session."""
        view = self.view_of(client_id)
        if view is not None:
            act(view)

    def join(self, client: viser.ClientHandle, code: str, remembered: bool = False) -> None:
        """Attach ``client`` to the session whose code it gave (a new one, or the running one after a
        reload). Wrong codes count against the client's address (:class:`AttemptLimiter`); a session
        that another page shows waits for that page to go, or for the experimenter to allow the move."""
        with self._lock:
            form = self._forms.get(client.client_id)
            if form is None or client.client_id in self.views or client.client_id in self.pending:
                return
        info = connection_info(client)
        address = info.address if info is not None else "unknown"
        wait = self.limiter.locked_for(address)
        if wait > 0:
            form.error.content = (
                f"Too many wrong codes from this computer. Please wait {math.ceil(wait)} s, or ask the "
                "experimenter."
            )
            return
        try:
            symbols = normalize(str(code))
            pid = self.manager.codes.lookup(symbols)
        except CodeError as exc:  # a typo (the check symbol says so): no look-up, not a guess
            form.error.content = participant_text(str(exc))
            if remembered:
                client.local_storage.remove_item(CODE_STORAGE_KEY)
            return
        if pid is None:
            locked = self.limiter.failed(address)
            self.manager.notice(
                f"wrong participant code from {address}"
                + (f": locked out for {locked:.0f} s" if locked else ""),
                "warning",
            )
            form.error.content = "This code is not valid. Please check it with the experimenter."
            if remembered:
                client.local_storage.remove_item(CODE_STORAGE_KEY)
            return
        self.limiter.succeeded(address)
        try:
            session = self.manager.join(pid)
        except JoinError as exc:
            form.error.content = participant_text(str(exc))
            if remembered:
                client.local_storage.remove_item(CODE_STORAGE_KEY)
            return
        client.local_storage.set_item(CODE_STORAGE_KEY, symbols)
        if session.attached_clients() - {client.client_id}:
            with self._lock:
                self.pending[client.client_id] = (session, time.monotonic())
            form.error.content = (
                "This session is open in another window or tab. Close that one, or ask the experimenter "
                "to move the session here."
            )
            self.manager.notice(f"{pid}: a second page waits to take the session over", "warning")
            return
        self._attach(client, session)

    def _attach(self, client: viser.ClientHandle, session: WebSession) -> None:
        with self._lock:
            form = self._forms.pop(client.client_id, None)
            self.pending.pop(client.client_id, None)
            if form is None:
                return  # disconnected meanwhile
        form.remove()
        view = ParticipantView(self, client, session)
        view.build()
        with self._lock:
            if client.client_id not in self.server.get_clients():
                return
            others = [v for v in self.views.values() if v.session is session]
            self.views[client.client_id] = view
        for old in others:
            old.supersede()
            session.detach(old.client.client_id)
        session.move_to = None
        session.attach(client.client_id)
        if self.offers_browser_webcam and session.snapshot.hand == WEBCAM_LABEL:
            self.start_webcam(view)  # a reload: the page's camera starts again (a new landmark input)

    def _retry_pending(self) -> None:
        """Pages waiting for a session: attach each once the other page is gone or the move is allowed."""
        with self._lock:
            pending = list(self.pending.items())
        connected = self.server.get_clients()
        for cid, (session, _since) in pending:
            client = connected.get(cid)
            if client is None:
                continue
            if session.move_to == cid or not (session.attached_clients() - {cid}):
                self._attach(client, session)

    def update(self, now: float) -> None:
        """Refresh every attached view (called by the scene worker at the scene rate)."""
        if self.pending:
            self._retry_pending()
        if now >= self._next_sweep:
            self._next_sweep = now + 1.0
            self.manager.sweep_idle(time.monotonic())
        with self._lock:
            views = list(self.views.values())
        connected = self.server.get_clients()
        for v in views:
            if v.client.client_id not in connected:
                continue  # gone; its disconnect callback is on its way
            try:
                v.update(now)
            except Exception as exc:  # noqa: BLE001 - one broken client never stops the others
                v.closed = True
                self.manager.notice(
                    f"{v.session.id}: participant view stopped: {type(exc).__name__}: {exc}", "error"
                )

    # ---- hand input ---------------------------------------------------------------------------------------
    def build_input_folder(self, view: ParticipantView) -> None:
        """The (collapsed) choice of hand input on a view's panel: names from the experimenter's list
        only (nothing a participant types reaches the file system or a socket)."""
        gui = view.client.gui
        names = tuple(self.inputs)
        with gui.add_folder("Hand input", expand_by_default=False):
            kind = gui.add_dropdown("Input", names, initial_value=names[0])
            apply = gui.add_button("Use this input")
            md = gui.add_markdown(f"Using: {view.session.snapshot.hand}")
            calib = gui.add_button("Calibrate my hand", visible=False) if self.offers_browser_webcam else None
            calib_md = gui.add_markdown("") if calib is not None else None

        def on_calibrate(event: Any) -> None:
            webcam = self.webcam_of(view.client.client_id)
            if not view.active(event) or webcam is None or calib_md is None:
                return

            def report(text: str) -> None:
                calib_md.content = participant_text(f"**{text}**")

            webcam.calibrate(report)

        if calib is not None:
            calib.on_click(on_calibrate)

        def on_apply(event: Any) -> None:
            if not view.active(event):
                return
            name = str(kind.value)
            spec = self.inputs.get(name)
            if spec is None:  # not one of ours: a hand-made message
                self.manager.notice(
                    f"{view.session.id}: input {name[:60]!r} is not offered: refused", "warning"
                )
                return
            if spec == BROWSER_WEBCAM:
                problem = self.start_webcam(view)
                if problem is not None:
                    md.content = participant_text(f"Could not use {name}: the camera is not available.")
                    self.manager.notice(f"{view.session.id}: browser webcam failed: {problem}", "warning")
                    return
                md.content = participant_text(f"Using: {name}")
                if calib is not None:
                    calib.visible = True
                return
            self.stop_webcam(view.client.client_id)
            if calib is not None:
                calib.visible = False
            if spec == MOUSE:
                view.session.use_gizmo("participant")
                md.content = "Using: mouse"
                return
            problem = view.session.use_input(spec, name, "participant")  # opened by the session's run
            if problem is not None:
                md.content = participant_text(f"Could not use {name}: the device or file is not available.")
                self.manager.notice(
                    f"{view.session.id}: input {name!r} ({spec}) failed: {problem}", "warning"
                )
                return
            md.content = participant_text(f"Using: {name}")

        apply.on_click(on_apply)

    def start_webcam(self, view: ParticipantView) -> str | None:
        """The participant's own webcam as the view's hand input (tracked in the page); None or why not."""
        cid = view.client.client_id
        with self._lock:
            webcam = self.webcams.get(cid)
            if webcam is None:
                sid = view.session.id
                webcam = self.webcams[cid] = BrowserWebcam(
                    view.client,
                    lambda spec, label: view.session.use_input(spec, label, "participant"),
                    lambda text, level: self.manager.notice(f"{sid}: {text}", level),
                    WEBCAM_LABEL,
                    self.landmarks,
                )
        return webcam.start()

    def stop_webcam(self, client_id: int) -> None:
        """Stop a page's webcam (its camera and the relay); the caller switches the session's input."""
        with self._lock:
            webcam = self.webcams.get(client_id)
        if webcam is not None:
            webcam.stop()

    def use_mouse(self, session: WebSession, who: str) -> None:
        """The experimenter's fallback: the session's hand goes back to the page's mouse controls (a
        browser webcam of its pages is turned off)."""
        with self._lock:
            cids = [cid for cid, v in self.views.items() if v.session is session]
        for cid in cids:
            self.stop_webcam(cid)
        session.use_gizmo(who)

    def webcam_of(self, client_id: int) -> BrowserWebcam | None:
        with self._lock:
            return self.webcams.get(client_id)


def input_choices(
    track_dir: Path | None,
    leap_url: str | None = None,
    webcam_url: str | None = None,
    browser_webcam: bool = False,
) -> dict[str, str]:
    """The experimenter's list of hand inputs: name shown -> what the server opens. The mouse, every
    recording in ``track_dir`` and the devices given (a Leap service's WebSocket URL, the webcam
    helper's landmark socket, the participant's own webcam tracked in their browser)."""
    out = {"Mouse": MOUSE}
    if browser_webcam:
        out[WEBCAM_LABEL] = BROWSER_WEBCAM
    if track_dir is not None and track_dir.is_dir():
        for p in sorted(track_dir.iterdir()):
            if p.is_file() and p.name.endswith((".jsonl", ".json.lz", ".ldj", ".json", ".ndjson")):
                out[f"Recorded hand: {p.name.split('.')[0]}"] = str(p.resolve())
    if leap_url:
        out["Leap Motion"] = leap_url
    if webcam_url:
        out["Webcam (this computer)"] = webcam_url
    return out
