"""One participant's page: the first-person scene, the hand controls, and a screen for every moment.

Moments follow the run's phase (one :class:`~app.session.RunSnapshot` per refresh): the onboarding
(consent, briefing pages, comprehension check), the practice (its criterion, a button that puts the
bar back), the staged start of each round (its task, Start round), the round (the task line; with
assisted cues also a line per state and a contact-force bar), the outcome screen, the questionnaire
(a row of nine buttons per statement), the debrief. Every text comes from the study's folder
(:class:`study.texts.StudyTexts`) and passes :func:`participant_text`, which refuses behaviour names.

The hand (:class:`HandControls`): drag it with the mouse (it moves across the view, at its distance
from the eye), the wheel, W/S or the arrow keys (farther, nearer: along the line of sight through the
hand's grasp point, so what it holds or would close on keeps its place on the screen and a bar
aligned on the screen goes straight in),
shift-drag up and down (the same for a trackpad), Space or the big button to close or open it. The
ring around the hand lights up while a close would take hold of the bar (the reach cue: a flat
screen has no stereo depth). The page only pushes into the session's gizmo; the run moves the
simulated hand. Every pose is clamped to the hand's workspace.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import viser

from app.hand.gizmo import GizmoSource
from app.handover.participant import GRASP_IN_PALM, HAND_WORKSPACE
from app.session import Command, RunSnapshot
from app.transforms import mat_from_quat
from app.web._guard import MessageBudget
from app.web._gui import set_value
from app.web._scene import SceneStream
from app.web._session import WebSession
from study.config import BEHAVIOURS, ParticipantSettings
from study.texts import StudyTexts

if TYPE_CHECKING:
    from app.web._participant import ParticipantApp

__all__ = ["EyeCamera", "HandControls", "ParticipantView", "participant_text"]

#: Contact force (N) at which the force cue is full (assisted cues).
FORCE_FULL_SCALE_N = 10.0
#: One wheel notch, W/S or arrow press moves the hand this far along the line of sight (m).
DEPTH_STEP_M = 0.01
#: Shift-drag: metres of depth (along the line of sight) per metre of vertical pointer motion on the
#: drag plane.
SHIFT_DRAG_DEPTH_GAIN = 1.0
#: The ring around the hand: plain, and lit while closing the hand would take hold of the bar (RGB, opacity).
HALO_PLAIN: tuple[tuple[int, int, int], float] = ((230, 235, 255), 0.12)
HALO_REACH: tuple[tuple[int, int, int], float] = ((0, 190, 255), 0.4)
#: The grasp button's label while the bar is within the hand's reach.
REACH_LABEL = "Close hand: the bar is in reach"
_HUD_PERIOD_S = 0.1
_NO_ANSWER = "(no answer)"


def participant_text(text: str, forbidden: Sequence[str] = BEHAVIOURS) -> str:
    """``text`` with any behaviour name replaced: a participant must never learn the condition."""
    low = text.lower()
    if not any(word in low for word in forbidden):
        return text
    out = text
    for word in forbidden:
        i = out.lower().find(word)
        while i >= 0:
            out = out[:i] + "\u2026" + out[i + len(word) :]
            i = out.lower().find(word)
    return out


@dataclass(frozen=True)
class EyeCamera:
    """The participant's first-person view: eye position (m, world), look-at point, up, vertical fov (rad)."""

    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    up: tuple[float, float, float]
    fov_rad: float

    @property
    def forward(self) -> np.ndarray:
        """Unit vector from the eye to the look-at point (world)."""
        d = np.asarray(self.look_at, dtype=float) - np.asarray(self.position, dtype=float)
        return d / np.linalg.norm(d)

    def sight(self, p_world: np.ndarray) -> np.ndarray:
        """Unit vector from the eye through ``p_world`` (world): the line of sight, along which a hand
        moves nearer or farther without moving on the screen."""
        d = np.asarray(p_world, dtype=float) - np.asarray(self.position, dtype=float)
        n = float(np.linalg.norm(d))
        return self.forward if n < 1e-6 else d / n


def _clamp(p: np.ndarray) -> np.ndarray:
    lo, hi = HAND_WORKSPACE
    return np.minimum(np.maximum(p, np.asarray(lo)), np.asarray(hi))


class HandControls:
    """Mouse, wheel and keys to a session's gizmo (module docs); called from UI threads only."""

    def __init__(self, gizmo: GizmoSource, eye: EyeCamera) -> None:
        self.gizmo = gizmo
        self.eye = eye
        self._palm0: np.ndarray | None = None
        self._grab0: np.ndarray | None = None

    def drag(self, phase: str, start: Sequence[float], end: Sequence[float], depth: bool = False) -> None:
        """A drag on the hand: ``start`` is the grabbed point, ``end`` the pointer on the drag plane (m,
        world). A plain drag moves the hand by end - start (across the view); ``depth`` moves it along
        the view by the vertical part of that motion (up: away from the eye)."""
        if phase == "start" or self._palm0 is None or self._grab0 is None:
            self._palm0 = self.gizmo.current().p_world_palm.copy()
            self._grab0 = np.asarray(start, dtype=float).copy()
        delta = np.asarray(end, dtype=float) - self._grab0
        if depth:
            up = np.asarray(self.eye.up, dtype=float)
            delta = SHIFT_DRAG_DEPTH_GAIN * float(delta @ up) * self.eye.sight(self._grasp_point(self._palm0))
        self.move_to(self._palm0 + delta)
        if phase == "end":
            self._palm0 = self._grab0 = None

    def step_depth(self, steps: float) -> None:
        """Move the hand ``steps`` depth steps away from the participant (negative: nearer) along the
        line of sight through its grasp point (between the fingers, where a held bar's axis passes):
        what the hand holds, or would close on, stays where it is on the screen. (Through the palm's
        origin, 2-3 cm beside it, a held bar drifted ~25 px across the screen over 25 cm of depth.)"""
        p = self.gizmo.current().p_world_palm
        self.move_to(p + steps * DEPTH_STEP_M * self.eye.sight(self._grasp_point(p)))

    def _grasp_point(self, p_world_palm: np.ndarray) -> np.ndarray:
        """The hand's grasp point (m, world) for the palm at ``p_world_palm``, oriented as now."""
        return p_world_palm + mat_from_quat(self.gizmo.current().q_world_palm) @ GRASP_IN_PALM

    def move_to(self, p_world: np.ndarray) -> None:
        self.gizmo.push_pose(_clamp(np.asarray(p_world, dtype=float)), self.gizmo.current().q_world_palm)

    def toggle_grasp(self) -> float:
        """Close an open hand, open a closed one; returns the new grasp (0 open, 1 closed)."""
        g = 0.0 if self.gizmo.current().grab >= 0.5 else 1.0
        self.gizmo.push_grasp(g)
        return g


#: Added to the consent text where the study offers the browser webcam as the hand input.
WEBCAM_CONSENT = (
    "**Webcam.** If you choose your webcam as the hand input, your hand is tracked inside this browser. "
    "The video never leaves your computer: only the positions of 21 points on your hand are sent to "
    "the study server and recorded."
)


class ParticipantView:
    """One participant client attached to one session (module docs)."""

    def __init__(self, app: ParticipantApp, client: viser.ClientHandle, session: WebSession) -> None:
        self.app = app
        self.client = client
        self.session = session
        self.texts: StudyTexts = app.texts
        self.settings: ParticipantSettings = app.settings
        self.closed = False
        self.superseded = False
        self.controls = HandControls(session.gizmo, app.eye)
        self.budget = MessageBudget()  # a flood from this page costs its own input, nobody's physics
        self._stream = SceneStream(client.scene, app.visuals, on_hand_drag=self._on_hand_drag)
        self._screen_key: tuple[Any, ...] | None = None
        self._modal: Any = None
        self._next_hud = 0.0
        self._shown_snap: RunSnapshot | None = None
        #: page clock times (s) at which the eye camera is sent again: viser's client can lose a camera
        #: set that arrives while its canvas mounts (the view then looks elsewhere, for good)
        self._camera_resend: list[float] | None = None
        self._briefing_page = 0
        self._check_index = 0
        self._check_tries = 0
        self._check_answers: list[int] = []
        self._check_wrong = 0
        self._q_round: int | None = None
        self._q_values: dict[str, int] = {}
        self._q_marks: dict[str, Any] = {}
        self._q_err: Any = None
        self._q_submit: Any = None
        self._q_error_shown: str | None = None
        self._grab_shown: tuple[float, bool] | None = None
        self._demo_err: Any = None

    # ---- building ---------------------------------------------------------------------------------------
    def build(self) -> None:
        s, gui = self.session, self.client.gui
        snap = s.snapshot
        self._stream.build(snap.scene)
        self._halo = self.client.scene.add_icosphere(
            "/input/halo", radius=0.055, color=HALO_PLAIN[0], opacity=HALO_PLAIN[1], position=self._palm()
        )
        self._halo.on_drag("left")(self._on_hand_drag)
        self._halo.on_drag("left", modifier="shift")(self._on_hand_drag)
        self._title = gui.add_markdown("")
        self._progress = gui.add_progress_bar(0.0, color="blue")
        self._task_md = gui.add_markdown("")
        self._state_md = gui.add_markdown("")
        self._start = gui.add_button("Start round", color="green", icon=viser.Icon.PLAYER_PLAY, visible=False)
        self._start.on_click(self._guard(lambda: self._submit("start_round")))
        self._grasp = gui.add_button("Close hand", color="teal", icon=viser.Icon.HAND_GRAB)
        self._grasp.on_click(self._guard(self._toggle_grasp))
        self._depth = gui.add_button_group("Hand distance", ("Nearer", "Farther"))
        self._depth.on_click(self._guard_event(self._on_depth_button))
        self._hint = gui.add_markdown(
            "<small>Drag the hand with the mouse &middot; wheel, W/S or shift-drag: nearer/farther "
            "&middot; Space: close/open the hand</small>"
        )
        self._practice_md = gui.add_markdown("", visible=False)
        self._reset = gui.add_button("Put the bar back", icon=viser.Icon.REFRESH, visible=False)
        self._reset.on_click(self._guard(lambda: self._submit("reset_practice")))
        self._ready = gui.add_button("I am ready to start", color="green", visible=False)
        self._ready.on_click(self._guard(lambda: self._submit("start_round")))
        self._force_md = gui.add_markdown("", visible=False)
        self._force = gui.add_progress_bar(0.0, color="green", visible=False)
        self.app.build_input_folder(self)

    # ---- helpers ----------------------------------------------------------------------------------------
    def _palm(self) -> tuple[float, float, float]:
        p = self.session.gizmo.current().p_world_palm
        return (float(p[0]), float(p[1]), float(p[2]))

    def active(self, event: Any) -> bool:
        return (
            not (self.closed or self.superseded)
            and getattr(event, "client_id", None) == self.client.client_id
        )

    def _guard(self, fn: Callable[[], Any]) -> Callable[[Any], None]:
        def cb(event: Any) -> None:
            if self.active(event):
                fn()

        return cb

    def _guard_event(self, fn: Callable[[Any], Any]) -> Callable[[Any], None]:
        def cb(event: Any) -> None:
            if self.active(event):
                fn(event)

        return cb

    def _submit(self, kind: Any, **args: Any) -> None:
        self.session.submit(Command(kind, "participant", args))

    # ---- the hand (UI threads: only the gizmo) ------------------------------------------------------------
    async def _on_hand_drag(self, event: Any) -> None:
        """A drag on the hand or its halo. Async (with no await inside): viser runs async callbacks in
        order on its event loop, so a drag's start, updates and end never race (its sync callbacks run
        on a thread pool); the body only pushes into the gizmo, which is quick."""
        if not self.active(event) or not self.session.uses_gizmo:
            return
        if event.phase == "update" and not self.budget.allow():
            return  # the next update carries the pointer anyway
        try:
            self.controls.drag(
                event.phase, event.start_position, event.end_position, depth=event.modifier == "shift"
            )
        except ValueError as exc:  # a malformed pose from the page: ignored, the experimenter is told
            self.app.manager.notice(f"{self.session.id}: hand drag ignored: {exc}", "warning")

    def _toggle_grasp(self) -> None:
        if self.session.uses_gizmo:
            self.controls.toggle_grasp()

    def _on_depth_button(self, event: Any) -> None:
        if self.session.uses_gizmo:
            self.controls.step_depth(-3.0 if self._depth.value == "Nearer" else 3.0)

    def on_wheel(self, delta_y: float) -> None:
        """The wheel on the locked view (positive: towards the participant, as a page scrolls down)."""
        if not self.closed and self.session.uses_gizmo and self.budget.allow():
            self.controls.step_depth(-float(np.clip(delta_y, -5.0, 5.0)))

    def on_key(self, code: str, down: bool, repeat: bool) -> None:
        """A key on the page (the patched client forwards the keys we listen to)."""
        if self.closed or self.superseded or not down or not self.budget.allow():
            return
        phase = self.session.snapshot.phase
        if code == "Space" and not repeat:
            self._toggle_grasp()
        elif code in ("KeyW", "ArrowUp") and self.session.uses_gizmo:
            self.controls.step_depth(1.0)
        elif code in ("KeyS", "ArrowDown") and self.session.uses_gizmo:
            self.controls.step_depth(-1.0)
        elif code in ("Enter", "NumpadEnter") and not repeat:
            if phase == "ready":
                self._submit("start_round")
            elif phase == "outcome":
                self._submit("continue")
            elif phase == "questionnaire":
                self._submit_answers()
        elif code.startswith("Digit") and phase == "questionnaire" and not repeat:
            self._rate_next(int(code[5:]))

    # ---- refresh (scene worker) ----------------------------------------------------------------------------
    def update(self, now: float) -> None:
        if self.closed or self.superseded:
            return
        snap = self.session.snapshot  # one snapshot per refresh: phase, round, status and scene agree
        if self._camera_resend is None:
            self._camera_resend = [now + 0.5, now + 2.0, now + 5.0]
        if self._camera_resend and now >= self._camera_resend[0]:
            self._camera_resend.pop(0)
            self.app.set_eye_camera(self.client)
        p = self._palm()
        if (
            snap is self._shown_snap
            and now < self._next_hud
            and self._screen_for(snap) == self._screen_key
            and self._halo.position is not None
            and np.linalg.norm(np.subtract(self._halo.position, p)) <= 1e-4
        ):
            return  # nothing new (the worker also refreshes when another session's frame arrives)
        self._shown_snap = snap
        with self.client.atomic():
            self._stream.push(snap.scene)
            if self._halo.position is None or np.linalg.norm(np.subtract(self._halo.position, p)) > 1e-4:
                self._halo.position = p
            if now >= self._next_hud or self._screen_for(snap) != self._screen_key:
                self._next_hud = now + _HUD_PERIOD_S
                self._hud(snap)
        self.client.flush()

    def _hud(self, snap: RunSnapshot) -> None:
        phase, st, ins = snap.phase, snap.status, self.texts.instructions
        k = snap.round_index
        if phase == "practice":
            title = "### Practice"
        elif phase in ("ready", "round", "outcome", "questionnaire") and k is not None:
            title = f"### Round {k + 1} of {snap.n_rounds}"
        elif phase == "done":
            title = "### Finished"
        else:
            title = "### Handover study"
        self._title.content = title
        set_value(self._progress, round(100.0 * snap.answered / max(snap.n_rounds, 1), 1))
        task = snap.task if phase in ("ready", "round", "outcome") else None
        self._task_md.content = participant_text(f"**{ins.for_task(task)}**") if task else ""
        if snap.paused:
            state = ins.phase.paused
        elif phase == "ready":
            state = ins.phase.ready
        elif phase == "round" and (self.settings.cues == "assisted" or st.get("cue") == "blocked"):
            state = ins.for_state(str(st.get("cue") or "approach"))
        elif phase == "starting":
            state = "Loading the scene\u2026"
        else:
            state = ""
        self._state_md.content = participant_text(state)
        self._start.visible = phase == "ready"
        hand_phase = phase in ("practice", "ready", "round")
        for h in (self._grasp, self._depth, self._hint):
            h.visible = hand_phase and self.session.uses_gizmo
        self._halo.visible = hand_phase and self.session.uses_gizmo
        grab = float(self.session.gizmo.current().grab)
        reach = (
            self.settings.reach_cue
            and phase in ("practice", "round")
            and grab < 0.5
            and bool(st.get("reach"))
            and self.session.uses_gizmo
        )
        # the true state: after a reload, and when a round resets the hand
        if (grab, reach) != self._grab_shown:
            self._grab_shown = (grab, reach)
            if grab >= 0.5:
                self._grasp.label, self._grasp.color = "Open hand", "orange"
            elif reach:
                self._grasp.label, self._grasp.color = REACH_LABEL, "cyan"
            else:
                self._grasp.label, self._grasp.color = "Close hand", "teal"
            self._halo.color, self._halo.opacity = HALO_REACH if reach else HALO_PLAIN
        self._practice_hud(snap)
        self._force_hud(snap)
        self._screens(snap)

    def _practice_hud(self, snap: RunSnapshot) -> None:
        practice = snap.phase == "practice"
        for h in (self._practice_md, self._reset):
            h.visible = practice
        if not practice:
            self._ready.visible = False
            return
        st, need = snap.status, self.settings.practice_grasps
        grasps = int(st.get("grasps", 0) or 0)
        left = _fmt_clock(float(st.get("remaining_s", 0.0) or 0.0))
        done = grasps >= need
        count = f"{min(grasps, need)} of {need}" if need else str(grasps)
        tick = " \u2714" if done and need else ""
        self._practice_md.content = participant_text(
            f"{self.texts.instructions.phase.practice}\n\nGrasps: **{count}**{tick} \u00b7 time left {left}"
        )
        self._ready.visible = done

    def _force_hud(self, snap: RunSnapshot) -> None:
        show = self.settings.cues == "assisted" and snap.phase in ("practice", "ready", "round")
        self._force.visible = self._force_md.visible = show
        if not show:
            return
        force = float(snap.status.get("contact_force_n", 0.0) or 0.0)
        if not math.isfinite(force):
            force = 0.0
        set_value(self._force, round(min(100.0, max(0.0, 100.0 * force / FORCE_FULL_SCALE_N)), 0))
        self._force_md.content = (
            f"**Contact force** {force:4.1f} N" if force >= 0.05 else "**Contact force** none"
        )

    # ---- screens (modals) --------------------------------------------------------------------------------
    def _screen_for(self, snap: RunSnapshot) -> tuple[Any, ...]:
        """Which screen the snapshot calls for (a change rebuilds the modal)."""
        phase = snap.phase
        if phase == "intro":
            steps = [s for s in ("consent", "briefing", "check", "demographics") if s not in snap.onboarded]
            step = steps[0] if steps else "wait"
            sub = {"briefing": self._briefing_page, "check": (self._check_index, self._check_tries)}.get(step)
            return ("intro", step, sub)
        if phase == "outcome":
            return ("outcome", snap.round_index, snap.attempt)
        if phase == "questionnaire":
            return ("questionnaire", snap.round_index)
        if phase in ("done", "ended", "failed"):
            return (phase,)
        return ("none",)

    def _screens(self, snap: RunSnapshot) -> None:
        key = self._screen_for(snap)
        if key == self._screen_key:
            if key[0] == "questionnaire":
                self._questionnaire_error(snap)
            elif key[1:2] == ("demographics",) and snap.onboarding_error and self._demo_err is not None:
                self._demo_err.content = participant_text(f"Not saved: {snap.onboarding_error}")
            return
        self._screen_key = key
        self._close_modal()
        kind = key[0]
        if kind == "intro":
            screens = {
                "consent": self._consent,
                "briefing": self._briefing,
                "check": self._check,
                "demographics": self._demographics,
            }
            screens.get(key[1], lambda: None)()
        elif kind == "outcome":
            self._outcome(snap)
        elif kind == "questionnaire":
            self._questionnaire(snap)
        elif kind in ("done", "ended", "failed"):
            self._end(snap)

    def _close_modal(self) -> None:
        if self._modal is not None:
            self._modal.close()
            self._modal = None

    def _consent(self) -> None:
        gui = self.client.gui
        with gui.add_modal("Before you start") as m:
            gui.add_markdown(participant_text(self.texts.consent))
            if self.app.offers_browser_webcam:
                gui.add_markdown(participant_text(WEBCAM_CONSENT))
            agree = gui.add_button("I agree to take part", color="green", icon=viser.Icon.CHECK)
            decline = gui.add_button("I do not agree", color="gray")
        agree.on_click(self._guard(lambda: self._submit("onboard", step="consent", record={"agreed": True})))
        decline.on_click(self._guard(lambda: self._submit("decline")))
        self._modal = m

    def _briefing(self) -> None:
        pages, i = self.texts.briefing, min(self._briefing_page, len(self.texts.briefing) - 1)
        page, gui = pages[i], self.client.gui
        with gui.add_modal(f"How it works ({i + 1} of {len(pages)})") as m:
            gui.add_markdown(participant_text(page.markdown))
            if page.image is not None:
                gui.add_image(_png(page.image), label=page.caption or None, format="png")
            last = i == len(pages) - 1
            nxt = gui.add_button("Continue" if last else "Next", color="green", icon=viser.Icon.ARROW_RIGHT)
            back = gui.add_button("Back", color="gray", visible=i > 0)
        nxt.on_click(self._guard(lambda: self._briefing_next(len(pages))))
        back.on_click(self._guard(lambda: self._briefing_turn(-1)))
        self._modal = m

    def _briefing_turn(self, step: int) -> None:
        self._briefing_page = max(0, self._briefing_page + step)

    def _briefing_next(self, n: int) -> None:
        if self._briefing_page >= n - 1:
            self._submit("onboard", step="briefing", record={"pages": n})
        else:
            self._briefing_page += 1

    def _check(self) -> None:
        qs, gui = self.texts.check, self.client.gui
        if not qs:
            self._submit("onboard", step="check", record={"answers": [], "tries": 0})
            return
        j = min(self._check_index, len(qs) - 1)
        q = qs[j]
        with gui.add_modal(f"A quick check ({j + 1} of {len(qs)})") as m:
            gui.add_markdown(participant_text(q.text))
            if self._check_tries:
                gui.add_markdown(participant_text(f"Not quite: {q.explain} Please choose again."))
            buttons = [gui.add_button(participant_text(opt), color="blue") for opt in q.options]
        for idx, b in enumerate(buttons):
            b.on_click(self._guard(functools.partial(self._check_answer, idx)))
        self._modal = m

    def _check_answer(self, idx: int) -> None:
        qs = self.texts.check
        q = qs[min(self._check_index, len(qs) - 1)]
        if idx != q.answer:
            self._check_tries += 1
            self._screen_key = None  # show the explanation
            return
        self._check_answers.append(idx)
        self._check_wrong += self._check_tries
        self._check_tries = 0
        if self._check_index + 1 < len(qs):
            self._check_index += 1
        else:
            record = {"answers": [q.id for q in qs], "wrong_tries": self._check_wrong}
            self._submit("onboard", step="check", record=record)

    def _demographics(self) -> None:
        form, gui = self.app.demographics, self.client.gui
        if form is None:
            self._submit("onboard", step="demographics", record={"answers": {}})
            return
        inputs: dict[str, Any] = {}
        with gui.add_modal(participant_text(form.title or "About you")) as m:
            if form.instructions:
                gui.add_markdown(participant_text(form.instructions))
            for f in form.fields:
                if f.type == "choice":
                    labels = (_NO_ANSWER, *(label for _, label in f.options))
                    inputs[f.id] = gui.add_dropdown(
                        participant_text(f.label), labels, initial_value=_NO_ANSWER
                    )
                else:
                    hint = f"{f.min} to {f.max}" if f.type == "integer" else "optional"
                    inputs[f.id] = gui.add_text(participant_text(f.label), "", hint=hint)
            self._demo_err = gui.add_markdown("")
            send = gui.add_button("Continue", color="green", icon=viser.Icon.ARROW_RIGHT)
            skip = gui.add_button("Skip these questions", color="gray")
        send.on_click(self._guard(lambda: self._send_demographics(inputs)))
        skip.on_click(
            self._guard(lambda: self._submit("onboard", step="demographics", record={"answers": {}}))
        )
        self._modal = m

    def _send_demographics(self, inputs: dict[str, Any]) -> None:
        form = self.app.demographics
        assert form is not None
        answers: dict[str, Any] = {}
        for f in form.fields:
            raw = str(inputs[f.id].value).strip()
            if f.type == "choice":
                if raw != _NO_ANSWER:
                    answers[f.id] = next(v for v, label in f.options if participant_text(label) == raw)
            elif raw and f.type == "integer":
                if not raw.isdigit():
                    self._demo_err.content = f"{f.label}: please give a whole number, or leave it empty."
                    return
                answers[f.id] = int(raw)
            elif raw:
                answers[f.id] = raw
        self._demo_err.content = "Saving\u2026"
        self._submit("onboard", step="demographics", record={"answers": answers})

    def _outcome(self, snap: RunSnapshot) -> None:
        outcome = dict(snap.last_outcome or {})
        task = snap.task or "r2h"
        text = self.texts.instructions.for_outcome(outcome, task)
        gui = self.client.gui
        with gui.add_modal("Round over") as m:
            gui.add_markdown(participant_text(f"### {text}"))
            cont = gui.add_button("Continue", color="green", icon=viser.Icon.ARROW_RIGHT)
        cont.on_click(self._guard(lambda: self._submit("continue")))
        self._modal = m

    def _questionnaire(self, snap: RunSnapshot) -> None:
        q = self.session.questionnaire
        gui = self.client.gui
        self._q_round = snap.round_index
        self._q_values = dict(self.app.drafts.get(f"{self.session.id}:{snap.round_index}", {}))
        self._q_marks = {}
        lo, hi = q.scale.min, q.scale.max
        options = tuple(str(v) for v in q.scale.values)
        with gui.add_modal(participant_text(q.title or "Questionnaire")) as m:
            if q.instructions:
                gui.add_markdown(participant_text(q.instructions))
            gui.add_markdown(f"**{lo}** = {q.scale.label(lo)} \u2026 **{hi}** = {q.scale.label(hi)}")
            for i, st in enumerate(q.statements):
                gui.add_markdown(participant_text(f"**{i + 1}. {st.text}**"))
                row = gui.add_button_group(f"Statement {i + 1}", options)
                row.on_click(self._guard_event(functools.partial(self._on_rating, st.id, row)))
                self._q_marks[st.id] = gui.add_markdown(self._mark(st.id))
            self._q_err = gui.add_markdown("")
            self._q_submit = gui.add_button("Submit", color="green", icon=viser.Icon.CHECK)
        self._q_submit.on_click(self._guard(self._submit_answers))
        self._q_error_shown = snap.answer_error
        self._modal = m

    def _mark(self, sid: str) -> str:
        v = self._q_values.get(sid)
        if v is None:
            return "<small>Your rating: \u2014</small>"
        label = self.session.questionnaire.scale.label(v) if self.settings.cues == "assisted" else None
        return f"<small>Your rating: **{v}**{f' ({label})' if label else ''}</small>"

    def _on_rating(self, sid: str, row: Any, event: Any) -> None:
        self._rate(sid, row.value)

    def _rate(self, sid: str, value: Any) -> None:
        try:
            v = int(str(value))
        except ValueError:
            return
        self._q_values[sid] = v
        self.app.drafts.setdefault(f"{self.session.id}:{self._q_round}", {})[sid] = v
        mark = self._q_marks.get(sid)
        if mark is not None:
            mark.content = self._mark(sid)

    def _rate_next(self, v: int) -> None:
        """Key 1-9: rate the first statement without a rating (then the next)."""
        q = self.session.questionnaire
        if not (q.scale.min <= v <= q.scale.max):
            return
        todo = [st.id for st in q.statements if st.id not in self._q_values]
        if todo:
            self._rate(todo[0], v)

    def _submit_answers(self) -> None:
        if self._q_round is None or self._q_err is None:
            return
        q = self.session.questionnaire
        missing = [str(i + 1) for i, st in enumerate(q.statements) if st.id not in self._q_values]
        if missing:
            self._q_err.content = f"Please rate every statement (missing: {', '.join(missing)})."
            return
        self._q_err.content = "Saving\u2026"
        self._q_submit.disabled = True
        self.session.answers.put(self._q_round, dict(self._q_values))

    def _questionnaire_error(self, snap: RunSnapshot) -> None:
        if snap.answer_error != self._q_error_shown and self._q_err is not None:
            self._q_error_shown = snap.answer_error
            if snap.answer_error:
                self._q_err.content = participant_text(f"Not saved: {snap.answer_error}")
                self._q_submit.disabled = False

    def _end(self, snap: RunSnapshot) -> None:
        gui = self.client.gui
        if snap.phase == "done":
            title, text = "Thank you", self.texts.debrief
        elif snap.phase == "ended" and snap.ended_reason == "declined consent":
            title, text = (
                "Thank you",
                "You chose not to take part. Thank you for your time; you can close this page.",
            )
        elif snap.phase == "ended":
            title, text = "Thank you", "The session has ended. Thank you for taking part."
        else:
            title, text = (
                "Sorry",
                "Something went wrong on our side. The experimenter has been told; please let them know.",
            )
        with gui.add_modal(title) as m:
            gui.add_markdown(participant_text(text))
        self._modal = m
        self._halo.visible = False

    def supersede(self) -> None:
        """Another window took over this session: stop streaming and say so."""
        self.superseded = True
        try:
            self._close_modal()
            with self.client.gui.add_modal("Session moved"):
                self.client.gui.add_markdown("Your session continues in another window or tab.")
            self._halo.visible = False
        except Exception:  # noqa: BLE001 - the client may be gone already
            pass


def _fmt_clock(seconds: float) -> str:
    s = max(0, int(math.ceil(seconds))) if math.isfinite(seconds) else 0
    return f"{s // 60}:{s % 60:02d}"


def _png(data: bytes) -> np.ndarray:
    """A PNG's pixels (for viser's image element)."""
    import io

    from PIL import Image

    with Image.open(io.BytesIO(data)) as im:
        return np.asarray(im.convert("RGB"))
