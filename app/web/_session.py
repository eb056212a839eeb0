"""The browser's sessions: a participant's :class:`~app.session.ParticipantRun` as the pages see it.

A ``WebSession`` holds what the pages add to a run: the gizmo the participant's page drives (the run's
hand, through a :class:`~app.session.FeedDriver`), the answer queue the questionnaire fills
(:class:`~app.session.QueuedAnswers`), which participant clients are attached (the run holds while
none is), and the plot series of the dashboard (sampled from the run's snapshots in the run's own
thread). The run, in its own thread, is the one owner of the simulation: UI callbacks only push into
the gizmo or the answer queue, or ``submit`` a command. Views read ``session.snapshot`` (one
immutable :class:`~app.session.RunSnapshot` per tick) and never see half an update.

``SessionManager`` holds the sessions of one server process, keyed by participant code (= the id in
the store), up to a limit; a failing session is isolated (the run ends in "failed", the error goes to
the experimenter's notices) and every other session carries on.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable
from typing import Any, Literal

import numpy as np

from app.hand.gizmo import GizmoSource
from app.hand.sources import open_source
from app.handover.participant import default_hand_start
from app.session import (
    Command,
    Event,
    FeedDriver,
    HandDriver,
    ParticipantRun,
    QueuedAnswers,
    RoundFactory,
    RunConfig,
    RunProcess,
    RunSnapshot,
    SessionSpec,
)
from app.sim.visuals import SceneVisuals
from study.codes import CodeBook
from study.store import Participant, StoreError, StudyStore

__all__ = ["Isolation", "JoinError", "SessionManager", "WebSession"]

#: Where a session's run lives: its own process (the default of ``serve``) or a thread of this one.
Isolation = Literal["process", "thread"]


class _Series:
    """Fixed-length ring of (t, columns...) samples; ``arrays()`` copies them out oldest first."""

    def __init__(self, n: int, columns: int) -> None:
        self._data = np.full((n, columns + 1), np.nan)
        self._n = 0
        self._lock = threading.Lock()

    def append(self, t: float, *values: float) -> None:
        with self._lock:
            self._data[self._n % len(self._data)] = (t, *values)
            self._n += 1

    def clear(self) -> None:
        with self._lock:
            self._n = 0

    def arrays(self) -> np.ndarray:
        with self._lock:
            n, cap = self._n, len(self._data)
            if n <= cap:
                return self._data[:n].copy()
            k = n % cap
            return np.concatenate([self._data[k:], self._data[:k]])


class WebSession:
    """One participant's run in the browser (module docstring). ``start()`` launches it.

    ``isolation``: ``"process"`` runs the ParticipantRun in its own process (:class:`RunProcess`; the
    default of ``serve``), ``"thread"`` in a thread of this process (``run`` is then the run itself,
    which tests that look inside a World use). The views see the same session either way.
    """

    def __init__(
        self,
        participant: Participant | str,
        cfg: RunConfig,
        visuals: SceneVisuals,
        make_round: RoundFactory | None = None,
        on_event: Any = None,
        pause_when_detached: bool = True,
        plot_every_s: float = 0.05,
        plot_points: int = 600,
        *,
        isolation: Isolation = "thread",
        store: StudyStore | None = None,
        publish_hz: float = 0.0,
        on_frame: Callable[[], None] | None = None,
    ) -> None:
        self.id = participant if isinstance(participant, str) else participant.id
        self._on_frame = on_frame
        self.isolation: Isolation = isolation
        self.answers: Any
        self.plots = _Series(plot_points, 2)  # t_s, gripper error (m), interaction force (N)
        self._plot_every_s = plot_every_s
        self._next_plot = 0.0
        self._plot_phase: tuple[str, int | None, int | None] | None = None
        self._attached: set[int] = set()
        self._lock = threading.Lock()
        self.detached_since: float | None = time.monotonic()  # no page since (None while one is attached)
        self.move_to: int | None = None  # the waiting client the experimenter allowed to take over
        self._on_event = on_event
        self.run: ParticipantRun | None = None
        self.proc: RunProcess | None = None
        if isolation == "process":
            if store is None or not isinstance(participant, str):
                raise ValueError("a session process needs the store and the participant's ID")
            spec = SessionSpec(
                store.config.to_dict(), str(store.root), participant, cfg, make_round, pause_when_detached,
                publish_hz, visuals.look,
            )  # fmt: skip
            self.proc = RunProcess(spec, on_snapshot=self._sample, on_event=self._event)
            try:
                self.proc.wait_ready()
            except BaseException:
                self.proc.kill()
                raise
            assert self.proc.questionnaire is not None
            self.questionnaire = self.proc.questionnaire
            self.gizmo: GizmoSource = self.proc.gizmo
            self.answers = self.proc.answers
            return
        assert not isinstance(participant, str)
        self.questionnaire = participant.questionnaire
        start = default_hand_start("r2h")
        self.gizmo = GizmoSource(side=cfg.hand_side, p_world_palm=start.p_world_palm)
        self.answers = QueuedAnswers()
        self.run = ParticipantRun(
            participant,
            cfg,
            FeedDriver(self.gizmo, "gizmo", owns_source=False),
            self.answers,
            visuals=visuals,
            make_round=make_round,
            hold=(lambda: not self.attached) if pause_when_detached else None,
            on_event=self._event,
            on_tick=self._sample,
        )

    # ---- run state (read by views) ----------------------------------------------------------------------
    @property
    def snapshot(self) -> RunSnapshot:
        """The run's newest snapshot (immutable)."""
        if self.proc is not None:
            snap = self.proc.snapshot
            assert snap is not None
            return snap
        assert self.run is not None
        return self.run.snapshot

    @property
    def events(self) -> collections.deque[Event]:
        if self.proc is not None:
            return self.proc.events
        assert self.run is not None
        return self.run.events

    @property
    def n_rounds(self) -> int:
        if self.proc is not None:
            return self.proc.n_rounds
        assert self.run is not None
        return self.run.n_rounds

    @property
    def alive(self) -> bool:
        if self.proc is not None:
            return self.proc.alive
        assert self.run is not None
        return self.run.alive

    @property
    def uses_gizmo(self) -> bool:
        """True while the browser's gizmo drives the hand."""
        if self.proc is not None:
            return self.proc.uses_gizmo
        assert self.run is not None
        hand = self.run.hand
        return isinstance(hand, FeedDriver) and hand.source is self.gizmo

    def lateness_s(self, last: int | None = None) -> np.ndarray:
        """The run's pacer lateness (s) of its latest ticks."""
        if self.proc is not None:
            return self.proc.lateness_s(last)
        assert self.run is not None
        return self.run.pacer.lateness_s(last)

    @property
    def ticks(self) -> int:
        """Control ticks of the run so far (as far as this process knows)."""
        if self.proc is not None:
            return self.proc.ticks
        assert self.run is not None
        return self.run.pacer.ticks

    @property
    def pid(self) -> int | None:
        """The session's process (None: it runs in this one)."""
        return self.proc.pid if self.proc is not None else None

    # ---- from other threads ------------------------------------------------------------------------------
    def start(self) -> None:
        if self.run is not None:
            self.run.start_thread()

    def log(self, text: str, level: Literal["info", "warning", "error"] = "info") -> None:
        """A timeline entry from this process."""
        if self.run is not None:
            self.run.log(text, level)
            return
        assert self.proc is not None
        self.proc._event(Event(time.time(), text, level))

    def submit(self, cmd: Command) -> None:
        if self.proc is not None:
            self.proc.submit(cmd)
            return
        assert self.run is not None
        self.run.submit(cmd)

    def set_hand(self, driver: HandDriver, source: str) -> None:
        """Drive the hand with ``driver`` from now on (the loop swaps it in; thread isolation only)."""
        if self.proc is not None:
            raise ValueError("a session process opens its own hand inputs: use use_input(spec)")
        self.submit(Command("set_hand", source, {"driver": driver}))

    def use_input(self, spec: str, label: str, source: str) -> str | None:
        """Drive the hand with the input ``spec`` (a recording or device the run opens; ``"gizmo"``: the
        page's mouse); returns None, or why it could not be opened."""
        if self.proc is not None:
            return self.proc.use_input(spec, label, source)
        if spec == "gizmo":
            self.use_gizmo(source)
            return None
        try:
            driver = FeedDriver(open_source(spec), label)
        except (ValueError, OSError) as exc:
            return str(exc)
        self.set_hand(driver, source)
        return None

    def use_gizmo(self, source: str) -> None:
        if self.proc is not None:
            self.proc.use_input("gizmo", "gizmo", source)
            return
        self.set_hand(FeedDriver(self.gizmo, "gizmo", owns_source=False), source)

    def attach(self, view_id: int) -> None:
        """A participant client now shows this session (resumes a held run)."""
        with self._lock:
            self._attached.add(view_id)
            self.detached_since = None
        if self.proc is not None:
            self.proc.set_attached(True)
        self.log(f"participant client {view_id} attached")

    def detach(self, view_id: int) -> None:
        with self._lock:
            was = view_id in self._attached
            self._attached.discard(view_id)
            if not self._attached and self.detached_since is None:
                self.detached_since = time.monotonic()
            none = not self._attached
        if self.proc is not None and none:
            self.proc.set_attached(False)
        if was:
            self.log(f"participant client {view_id} detached", "warning")

    @property
    def attached(self) -> bool:
        with self._lock:
            return bool(self._attached)

    def attached_clients(self) -> set[int]:
        with self._lock:
            return set(self._attached)

    def join(self, timeout_s: float | None = None) -> None:
        if self.proc is not None:
            self.proc.join(timeout_s)
            return
        assert self.run is not None
        self.run.join(timeout_s)

    def kill(self) -> None:
        """End the session's process at once (a crash, for tests and the experimenter's last resort)."""
        if self.proc is not None:
            self.proc.kill()

    # ---- the run's thread ----------------------------------------------------------------------------------
    def _event(self, ev: Event) -> None:
        if self._on_event is not None:
            self._on_event(self, ev)

    def _sample(self, snap: RunSnapshot) -> None:
        """Announce a session process's new frame (``on_frame``), then take plot samples from the
        run's snapshots (in the run's thread, or the relay's; cheap)."""
        if self._on_frame is not None:
            self._on_frame()
        key = (snap.phase, snap.round_index, snap.attempt)
        if key != self._plot_phase:
            self._plot_phase = key
            self._next_plot = 0.0
            if snap.phase == "round":
                self.plots.clear()
        st = snap.status
        t = float(st.get("t_s", 0.0))
        if snap.phase == "round" and t >= self._next_plot:
            self._next_plot = t + self._plot_every_s
            self.plots.append(
                t, float(st.get("gripper_error_m", 0.0)), float(st.get("interaction_force_n", 0.0))
            )


#: Why the server ended a session no page showed for a while (a participant may resume it by code).
IDLE_REASON = "no page for a while"


def _shown(code: str, limit: int = 40) -> str:
    """A code as the dashboard log shows it: quoted, cut to ``limit`` characters (a page may send 10 kB)."""
    return repr(code) if len(code) <= limit else repr(code[:limit]) + f"\u2026 ({len(code)} characters)"


class JoinError(Exception):
    """Why a participant cannot join; the message is safe to show to that participant."""


class SessionManager:
    """All sessions of one server process, keyed by participant code (= participant id in the store).

    ``notices`` collects what the experimenter must see (errors, refusals, disconnects): a deque of
    ``(wall_s, level, text)``, appended from any thread.
    """

    def __init__(
        self,
        store: StudyStore,
        visuals: SceneVisuals,
        cfg: RunConfig,
        make_round: RoundFactory | None = None,
        max_sessions: int = 4,
        pause_when_detached: bool = True,
        idle_end_s: float | None = 600.0,
        isolation: Isolation = "thread",
        publish_hz: float = 0.0,
    ) -> None:
        if max_sessions < 1:
            raise ValueError(f"max_sessions: {max_sessions} must be >= 1")
        if isolation not in ("process", "thread"):
            raise ValueError(f"isolation: expected 'process' or 'thread', got {isolation!r}")
        self.store = store
        self.study = store.config
        self.visuals = visuals
        self.cfg = cfg
        self.make_round = make_round
        self.max_sessions = max_sessions
        self.pause_when_detached = pause_when_detached
        self.idle_end_s = idle_end_s
        self.isolation: Isolation = isolation
        self.publish_hz = publish_hz
        self.codes = CodeBook(store.study_dir)
        self._sessions: dict[str, WebSession] = {}
        self._starting: set[str] = set()  # session processes being started (outside the lock)
        self._lock = threading.Lock()
        self.notices: collections.deque[tuple[float, str, str]] = collections.deque(maxlen=300)
        #: called (in a relay thread) when a session process has published a frame: the scene worker's kick
        self.on_frame: Callable[[], None] | None = None

    def notice(self, text: str, level: str = "info") -> None:
        self.notices.append((time.time(), level, text))

    def _frame(self) -> None:
        if self.on_frame is not None:
            self.on_frame()

    def _session_event(self, s: WebSession, ev: Event) -> None:
        if ev.level != "info":
            self.notice(f"{s.id}: {ev.text.splitlines()[0]}", ev.level)

    def sessions(self) -> list[WebSession]:
        with self._lock:
            return list(self._sessions.values())

    def get(self, code: str) -> WebSession | None:
        with self._lock:
            return self._sessions.get(code)

    def create_participant(self, participant: str | None = None) -> tuple[str, str]:
        """Create a participant in the store (the next free ``P01``, ``P02``, ... when no ID is given;
        StoreError names what is wrong) and issue its code; returns (ID, code)."""
        pid = participant or self.next_id()
        p = self.store.create_participant(pid)
        p.close()
        code = self.codes.issue(pid)
        self.notice(f"participant {pid} created; a code was issued")
        return pid, code

    def issue_code(self, participant: str) -> str:
        """A new code for an existing participant (the old one stops working)."""
        if participant not in self.store.participants():
            raise StoreError(f"unknown participant {participant!r} in {self.store.study_dir}")
        code = self.codes.issue(participant)
        self.notice(f"participant {participant}: a new code was issued (the old one no longer works)")
        return code

    def next_id(self) -> str:
        """The first free ``P<nn>`` of the study."""
        taken = set(self.store.participants())
        n = 1
        while f"P{n:02d}" in taken:
            n += 1
        return f"P{n:02d}"

    def sweep_idle(self, now_s: float) -> None:
        """End the sessions no page has shown for ``idle_end_s`` (their slot is freed; the participant
        resumes later with the same code)."""
        if self.idle_end_s is None:
            return
        for s in self.sessions():
            gone = s.detached_since
            if s.alive and s.snapshot.live and gone is not None and now_s - gone >= self.idle_end_s:
                s.submit(Command("end_session", "server", {"reason": IDLE_REASON}))
                self.notice(f"{s.id}: no page for {self.idle_end_s:.0f} s: session ended (resumable by code)")

    def join(self, participant: str, timeout_s: float = 60.0) -> WebSession:
        """The session of ``participant`` (an ID a code was looked up for): the running one (a reload),
        or a new one resumed at next_round() (also after the server ended it for being idle, or after its
        process died). A session process starts outside the manager's lock (the views keep streaming)."""
        code = participant
        end = time.monotonic() + timeout_s
        while True:
            with self._lock:
                if code in self._starting:
                    starting = True
                else:
                    starting = False
                    s = self._running(code)
                    if s is not None:
                        return s
                    live = sum(1 for x in self._sessions.values() if x.snapshot.live) + len(self._starting)
                    if live >= self.max_sessions:
                        self.notice(
                            f"join refused for {_shown(code)}: {live} sessions running "
                            f"(limit {self.max_sessions})",
                            "warning",
                        )
                        raise JoinError("The study is full right now. Please wait a moment and try again.")
                    if self.isolation == "thread":
                        s = self._new_thread_session(code)
                        self._sessions[code] = s
                        break
                    self._starting.add(code)
            if starting:  # another page of the same participant is starting it: wait for that one
                if time.monotonic() > end:
                    raise JoinError("Your session is starting; please try again in a moment.")
                time.sleep(0.05)
                continue
            try:
                s = WebSession(
                    code, self.cfg, self.visuals, self.make_round, self._session_event,
                    pause_when_detached=self.pause_when_detached, isolation="process", store=self.store,
                    publish_hz=self.publish_hz, on_frame=self._frame,
                )  # fmt: skip
            except StoreError as exc:
                self.notice(f"join refused for {_shown(code)}: {exc}", "warning")
                raise JoinError("This code is not valid. Please check it with the experimenter.") from None
            except Exception as exc:
                self.notice(f"{code}: the session could not start: {type(exc).__name__}: {exc}", "error")
                raise JoinError("Your session could not start. Please tell the experimenter.") from None
            finally:
                with self._lock:
                    self._starting.discard(code)
            with self._lock:
                self._sessions[code] = s
            break
        k = s.snapshot.round_index
        where = f" in process {s.pid}" if s.pid is not None else ""
        s.log("session created" + (f" (resuming at round {k})" if k else "") + where)
        s.start()
        return s

    def _running(self, code: str) -> WebSession | None:
        """The session to rejoin (under the lock), None when a new one is to start; JoinError when the
        participant may not go on."""
        s = self._sessions.get(code)
        if s is None:
            return None
        phase, why = s.snapshot.phase, s.snapshot.ended_reason
        if s.snapshot.live or phase == "done":
            return s
        if phase == "ended" and why == "declined consent":
            raise JoinError("You chose not to take part. Thank you for your time.")
        if phase == "ended" and why != IDLE_REASON:
            raise JoinError("This session was ended by the experimenter. Please ask the experimenter.")
        if s.alive:
            raise JoinError("Your session is stopping; please try again in a moment.")
        return None

    def _new_thread_session(self, code: str) -> WebSession:
        try:
            opened = self.store.open_participant(code)
        except StoreError as exc:
            self.notice(f"join refused for {_shown(code)}: {exc}", "warning")
            raise JoinError("This code is not valid. Please check it with the experimenter.") from None
        try:
            return WebSession(
                opened,
                self.cfg,
                self.visuals,
                self.make_round,
                self._session_event,
                pause_when_detached=self.pause_when_detached,
            )
        except Exception:
            opened.close()
            raise

    def stop_all(self, timeout_s: float = 5.0) -> None:
        """End every session and wait for their loops (a session process that does not end is killed:
        its outcome of an open attempt is then recorded by the next resume, as after a crash)."""
        for s in self.sessions():
            if s.alive:
                s.submit(Command("end_session", "server", {"reason": "the server stopped"}))
        end = time.monotonic() + timeout_s
        for s in self.sessions():
            s.join(max(0.1, end - time.monotonic()))
            if s.proc is not None and s.proc.process.is_alive():
                s.kill()
                s.join(1.0)
