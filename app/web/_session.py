"""Sessions: one participant's World, Activity, hand input and loop thread; the manager of all of them.

A ``Session`` is the one owner of its simulation. Its loop thread runs, in order: the practice (when
the participant has not started round 0), then for each round from ``Participant.next_round()``:
wait for a start ("ready"), ``begin_round`` -> ``make_round(...)`` -> tick until finished ->
``record_outcome`` -> questionnaire -> ``submit_answers``. Ticks are paced by the wall clock at
``control_dt_s``; a late loop runs its ticks back to back until it has caught up, and when it is more
than ``max_lag_s`` behind it drops the backlog (counted in ``dropped_lag_s``).

UI threads never call into the World, the Activity or the participant's store handle: they put a
``Command`` on ``session.commands`` (drained at the start of each tick) or push into the session's
GizmoSource. The loop publishes what the views read: ``snapshot`` (scene), ``status`` (the
activity's status dict), ``phase``, ``events`` (the experimenter's timeline) and the plot series,
each replaced as a whole (reads never see half an update).

An exception in a session's loop is caught there: the session is marked "failed", the error goes
to the experimenter's timeline and notices, and every other session carries on.
"""

from __future__ import annotations

import collections
import math
import queue
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from app.hand.frame import HandFrame, sample_track
from app.hand.gizmo import GizmoSource
from app.hand.source import HandSource, LiveHandSource
from app.sim.scene import SceneConfig
from app.sim.world import World
from app.web._activity import Activity, PracticeActivity, RoundFactory
from app.web._scene import GeomTable, Snapshot, snapshot_of
from study.config import StudyConfig
from study.store import Participant, StoreError, StudyStore

__all__ = [
    "Command",
    "Event",
    "HandFeed",
    "JoinError",
    "Session",
    "SessionConfig",
    "SessionManager",
    "round_seed",
]

Phase = Literal["starting", "practice", "ready", "round", "questionnaire", "done", "ended", "failed"]
CommandKind = Literal[
    "start_round",
    "abort_round",
    "repeat_round",
    "mark_failure",
    "skip_practice",
    "end_session",
    "answers",
    "set_input",
]
COMMAND_KINDS: tuple[str, ...] = CommandKind.__args__  # type: ignore[attr-defined]
LIVE_PHASES = ("starting", "practice", "ready", "round", "questionnaire")


def round_seed(participant_seed: int, round_index: int, attempt: int) -> int:
    """The seed of one attempt at a round: ``SeedSequence([participant_seed, round, attempt])``, a uint32."""
    return int(np.random.SeedSequence([participant_seed, round_index, attempt]).generate_state(1)[0])


@dataclass(frozen=True)
class Command:
    """A request to a session's loop. ``source``: "participant" or "experimenter" (for the timeline)."""

    kind: CommandKind
    source: str
    args: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Event:
    """One timeline entry: wall-clock time (s since the epoch), text, level."""

    wall_s: float
    text: str
    level: Literal["info", "warning", "error"] = "info"


@dataclass(frozen=True)
class SessionConfig:
    """Rates and limits of a session loop (seconds unless said otherwise).

    control_dt_s: simulated (and wall-clock) time per tick; a multiple of the physics step.
    practice_s: practice duration; 0 skips it. max_lag_s: a loop further behind drops its backlog.
    pause_when_detached: stop ticking while no participant client is attached (a reload or a lost
    connection does not run the round without the participant). status_every / plot_every: ticks
    between status refreshes and plot samples. plot_points: samples kept per series.
    """

    control_dt_s: float = 0.004
    practice_s: float = 600.0
    max_lag_s: float = 0.05
    pause_when_detached: bool = True
    idle_poll_s: float = 0.02
    status_every: int = 4
    plot_every: int = 5
    plot_points: int = 600
    lateness_points: int = 8192
    scene: SceneConfig = SceneConfig()
    #: Where the hand starts (m, world): in front of the participant's right shoulder, below the eye.
    p_world_hand_start: tuple[float, float, float] = (0.30, 0.10, 0.0)

    def __post_init__(self) -> None:
        steps = self.control_dt_s / self.scene.physics_dt_s
        if self.control_dt_s <= 0 or abs(steps - round(steps)) > 1e-6:
            raise ValueError(
                f"control_dt_s: {self.control_dt_s} s is not a multiple of the physics step "
                f"{self.scene.physics_dt_s} s"
            )
        if not (math.isfinite(self.practice_s) and self.practice_s >= 0):
            raise ValueError(f"practice_s: {self.practice_s!r} s must be finite and >= 0")
        if self.max_lag_s <= 0:
            raise ValueError(f"max_lag_s: {self.max_lag_s} s must be > 0")


class HandFeed:
    """A session's current hand input, sampled by the loop: live sources give their newest frame,
    recordings are replayed in a loop on the session's input clock (s)."""

    def __init__(self, source: HandSource, label: str) -> None:
        self.source = source
        self.label = label
        self.live = isinstance(source, LiveHandSource)
        self._frames: list[HandFrame] = []
        self._i = 0
        self._t0 = 0.0
        self._duration = 0.0
        source.open()
        if not self.live:
            self._frames = list(source)
            if not self._frames:
                raise ValueError(f"{label}: the recording has no frames")
            self._t0 = self._frames[0].t_s
            self._duration = max(self._frames[-1].t_s - self._t0, 1e-9)

    def frame(self, t_s: float) -> HandFrame | None:
        """The frame to use at input-clock time ``t_s`` (s), or None when there is none yet."""
        if self.live:
            return self.source.latest()  # type: ignore[attr-defined]
        t = self._t0 + math.fmod(t_s, self._duration)
        if t < self._frames[self._i].t_s:
            self._i = 0  # the loop wrapped around
        f, self._i = sample_track(self._frames, t, self._i)
        return f

    def close(self) -> None:
        self.source.close()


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

    def arrays(self) -> np.ndarray:
        with self._lock:
            n, cap = self._n, len(self._data)
            if n <= cap:
                return self._data[:n].copy()
            k = n % cap
            return np.concatenate([self._data[k:], self._data[:k]])


class _Pacer:
    """Wall-clock pacing at ``dt`` (s) with bounded catch-up (module docstring)."""

    def __init__(
        self, dt: float, max_lag_s: float, clock: Callable[[], float], sleep: Callable[[float], None]
    ):
        self.dt = dt
        self.max_lag_s = max_lag_s
        self._clock = clock
        self._sleep = sleep
        self._next = clock()
        self.dropped_s = 0.0

    def rebase(self) -> None:
        self._next = self._clock()

    def wait(self) -> float:
        """Sleep until the next tick is due; returns how late (s) this tick starts (>= 0)."""
        now = self._clock()
        if self._next > now:
            self._sleep(self._next - now)
            now = self._clock()
        late = max(0.0, now - self._next)
        if late > self.max_lag_s:
            self.dropped_s += late
            self._next = now
        self._next += self.dt
        return late


class _Stop(Exception):
    """Raised inside the loop when the session ends."""


class Session:
    """One participant's simulation, loop thread and state (module docstring).

    Built by SessionManager.join; ``start()`` launches the loop thread. Attributes read by the views
    are written by the loop thread only.
    """

    def __init__(
        self,
        participant: Participant,
        study: StudyConfig,
        table: GeomTable,
        make_round: RoundFactory,
        cfg: SessionConfig,
        on_event: Callable[[Session, Event], None] | None = None,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.participant = participant
        self.id = participant.id
        self.study = study
        self.questionnaire = participant.questionnaire
        self.n_rounds = len(participant.schedule)
        self.table = table
        self.cfg = cfg
        self._make_round = make_round
        self._on_event = on_event
        self._clock = clock
        self._sleep = sleep
        self.commands: queue.Queue[Command] = queue.Queue()
        self.gizmo = GizmoSource(side=cfg.scene.hand_side or "right", p_world_palm=cfg.p_world_hand_start)
        self.feed = HandFeed(self.gizmo, "gizmo")
        self.events: collections.deque[Event] = collections.deque(maxlen=500)
        self.plots = _Series(cfg.plot_points, 2)  # t_s, gripper error (m), interaction force (N)
        self._lateness = np.zeros(cfg.lateness_points)
        self._n_ticks = 0
        self.phase: Phase = "starting"
        self.status: dict[str, Any] = {}
        self.snapshot: Snapshot | None = None
        self.round_index: int | None = None
        self.attempt: int | None = None
        self.task: str | None = None
        self.behaviour: str | None = None
        self.failed_attempts = 0
        self.marked_failures = 0
        self.answered = len(participant.answers())
        self.answer_error: str | None = None
        self.error: str | None = None
        self.paused = False
        self._attached: set[int] = set()
        self._attach_lock = threading.Lock()
        self._seq = 0
        self._input_t = 0.0
        self._ended_reason: str | None = None
        self._start_requested = False
        self._skip_practice = False
        self._repeat_requested = False
        self._abort_reason: str | None = None
        self._activity: Activity | None = None
        self._open_attempt: tuple[int, int] | None = None
        self._pacer = _Pacer(cfg.control_dt_s, cfg.max_lag_s, clock, sleep)
        self._thread = threading.Thread(target=self._run, name=f"session-{self.id}", daemon=True)
        # Built here (before any view exists) so that the first snapshot is there for every view.
        self.world = self._new_world()
        self._publish(self.world, self.feed.frame(0.0))

    # ---- called from other threads --------------------------------------------------------------------
    def start(self) -> None:
        """Launch the loop thread."""
        self._thread.start()

    def submit(self, cmd: Command) -> None:
        """Enqueue a command for the loop (any thread)."""
        self.commands.put(cmd)

    def attach(self, view_id: int) -> None:
        """A participant client now shows this session (resumes a paused loop)."""
        with self._attach_lock:
            self._attached.add(view_id)
        self.log(f"participant client {view_id} attached")

    def detach(self, view_id: int) -> None:
        with self._attach_lock:
            was = view_id in self._attached
            self._attached.discard(view_id)
        if was:
            self.log(f"participant client {view_id} detached", "warning")

    @property
    def attached(self) -> bool:
        with self._attach_lock:
            return bool(self._attached)

    @property
    def live(self) -> bool:
        """True until the session is done, ended or failed."""
        return self.phase in LIVE_PHASES

    @property
    def alive(self) -> bool:
        """True while the loop thread runs."""
        return self._thread.is_alive()

    def join(self, timeout_s: float | None = None) -> None:
        self._thread.join(timeout_s)

    @property
    def ticks(self) -> int:
        """Ticks run so far (all activities)."""
        return self._n_ticks

    def lateness_s(self, last: int | None = None) -> np.ndarray:
        """How late (s) each of the most recent ticks started, oldest first: the last ``last`` ticks,
        or all that are kept (``cfg.lateness_points``)."""
        n_total, cap = self._n_ticks, len(self._lateness)
        n = min(n_total, cap) if last is None else min(last, n_total, cap)
        idx = (np.arange(n_total - n, n_total)) % cap
        return self._lateness[idx].copy()

    @property
    def dropped_lag_s(self) -> float:
        return self._pacer.dropped_s

    def log(self, text: str, level: Literal["info", "warning", "error"] = "info") -> None:
        ev = Event(time.time(), text, level)
        self.events.append(ev)
        if self._on_event is not None:
            self._on_event(self, ev)

    # ---- the loop --------------------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            self._main()
        except _Stop:
            self._close_open_attempt(self._ended_reason or "session ended")
            self.log(f"session ended: {self._ended_reason}")
            self.phase = "ended"
        except Exception as exc:  # noqa: BLE001 - a session's failure must never reach another
            self.error = f"{type(exc).__name__}: {exc}"
            self.log(f"session failed: {self.error}\n{traceback.format_exc(limit=8)}", "error")
            try:
                self._close_open_attempt(f"session failed: {self.error}")
            except Exception as exc2:  # noqa: BLE001
                self.log(f"could not record the interrupted attempt: {exc2}", "error")
            self.phase = "failed"  # last: whoever sees "failed" also finds the report and the outcome
        finally:
            for closer in (self.feed.close, self.gizmo.close, self.participant.close):
                try:
                    closer()
                except Exception as exc:  # noqa: BLE001
                    self.log(f"cleanup: {exc}", "warning")

    def _main(self) -> None:
        p = self.participant
        k = p.next_round()
        start_now = False
        if k == 0 and not p.attempts(0) and self.cfg.practice_s > 0:
            start_now = self._practice()
        while k is not None:
            if not start_now:
                self._wait_ready(k)
            start_now = False
            how = self._round(k)
            if how == "repeat":
                start_now = True
                continue
            if how == "aborted":
                continue
            if self._questionnaire(k) == "repeat":
                start_now = True
                continue
            k = p.next_round()
        self.phase = "done"
        self.status = {**self.status, "instruction": "", "phase": "done"}
        self.log("all rounds answered: session complete")

    def _new_world(self) -> World:
        w = World(self.cfg.scene)
        if w.m.ngeom != self.table.ngeom:
            raise RuntimeError(
                f"the session's model has {w.m.ngeom} geoms, the scene table {self.table.ngeom}"
            )
        f = self.feed.frame(self._input_t)
        if w.has_hand and f is not None and f.tracked:
            w.set_hand_pose(f.p_world_palm, f.q_world_palm)  # where the participant holds it: no jump
        return w

    def _practice(self) -> bool:
        """Run the practice; True when the experimenter asked to start round 0 right away."""
        act = PracticeActivity(
            self.world, self.cfg.practice_s, self.cfg.control_dt_s, p_world_bar=np.zeros(3)
        )
        self.phase = "practice"
        self.log(f"practice started ({self.cfg.practice_s:.0f} s)")
        self._run_activity(act, lambda: self._skip_practice or self._start_requested)
        skipped = self._skip_practice or self._start_requested
        if skipped:
            act.abort("skipped by the experimenter")
        self.log(f"practice finished after {act.t_s:.1f} s" + (" (skipped)" if skipped else ""))
        start = self._start_requested
        self._start_requested = False
        return start

    def _wait_ready(self, k: int) -> None:
        self._start_requested = False
        self.round_index = k
        r = self.participant.schedule[k]
        self.task, self.behaviour = r.task, r.behaviour
        act = PracticeActivity(
            self.world,
            math.inf,
            self.cfg.control_dt_s,
            phase="ready",
            instruction=f"Round {k + 1} of {self.n_rounds}: press Start round when you are ready.",
        )
        self.phase = "ready"
        self._run_activity(act, lambda: self._start_requested)
        self._start_requested = False

    def _round(self, k: int) -> Literal["finished", "aborted", "repeat"]:
        p = self.participant
        r = p.schedule[k]
        a = p.begin_round(k)
        self._open_attempt = (k, a.attempt)
        self.round_index, self.attempt, self.task, self.behaviour = k, a.attempt, r.task, r.behaviour
        self.marked_failures = 0
        self._abort_reason = None
        self._repeat_requested = False
        seed = round_seed(p.seed, k, a.attempt)
        self.log(
            f"round {k} attempt {a.attempt} started: task {r.task}, behaviour {r.behaviour}, seed {seed}"
        )
        world = self._new_world()
        act = self._make_round(world, r.task, r.behaviour, self.feed.source, a.mcap_path, seed)
        self.world = world
        self.phase = "round"
        self._run_activity(act, lambda: False)
        result = act.result()
        outcome: dict[str, Any] = dict(result) if isinstance(result, dict) else {}
        if not outcome:
            outcome = {"success": False, "reason": "the round ended without a result"}
        if self.marked_failures:
            outcome["marked_failures"] = self.marked_failures
        if self._abort_reason is not None:
            outcome["aborted"] = self._abort_reason
            outcome["success"] = False
        self._record(k, a.attempt, outcome)
        self.failed_attempts = int(self.status.get("failed_attempts", 0) or 0)
        self.log(
            f"round {k} attempt {a.attempt} ended: success={outcome.get('success')}, "
            f"reason={outcome.get('reason')!r}, failed attempts {outcome.get('failed_attempts', 0)}"
        )
        if self._repeat_requested:
            return "repeat"
        if self._abort_reason is not None:
            return "aborted"
        return "finished"

    def _record(self, k: int, attempt: int, outcome: dict[str, Any]) -> None:
        try:
            self.participant.record_outcome(k, attempt, outcome)
        except StoreError as exc:
            self.log(f"the round's outcome was not storable ({exc}); stored a failure instead", "error")
            self.participant.record_outcome(
                k, attempt, {"success": False, "reason": f"invalid outcome from the round runner: {exc}"}
            )
        self._open_attempt = None

    def _close_open_attempt(self, reason: str) -> None:
        if self._open_attempt is not None and not self.participant.closed:
            k, attempt = self._open_attempt
            self._record(k, attempt, {"success": False, "reason": reason})

    def _questionnaire(self, k: int) -> Literal["answered", "repeat"]:
        self.answer_error = None
        self.phase = "questionnaire"
        self.log(f"questionnaire for round {k} shown")
        while True:
            try:
                cmd = self.commands.get(timeout=self.cfg.idle_poll_s)
            except queue.Empty:
                continue
            if cmd.kind == "answers":
                if cmd.args.get("round") != k:
                    self.log(f"answers for round {cmd.args.get('round')!r} ignored (expected {k})", "warning")
                    continue
                try:
                    self.participant.submit_answers(k, cmd.args.get("answers"))  # type: ignore[arg-type]
                except StoreError as exc:
                    self.answer_error = str(exc)
                    self.log(f"answers refused: {exc}", "warning")
                    continue
                self.answered = len(self.participant.answers())
                self.log(f"answers for round {k} stored: {cmd.args.get('answers')}")
                return "answered"
            if cmd.kind == "repeat_round":
                self.log(f"round {k} repeated by the {cmd.source} before its questionnaire")
                return "repeat"
            self._handle(cmd, None)

    def _run_activity(self, act: Activity, stop: Callable[[], bool]) -> None:
        """Tick ``act`` at its control rate until it finishes or ``stop()``; commands drained per tick."""
        self._activity = act
        pacer = self._pacer
        pacer.rebase()
        dt = act.control_dt_s
        pacer.dt = dt
        n = 0
        status_every, plot_every = self.cfg.status_every, self.cfg.plot_every
        try:
            while not act.finished and not stop():
                late = pacer.wait()
                self._drain(act)
                if act.finished or stop():
                    break
                if self.cfg.pause_when_detached and not self.attached:
                    if not self.paused:
                        self.paused = True
                        self.log("paused: no participant client attached", "warning")
                    self._sleep(self.cfg.idle_poll_s)
                    pacer.rebase()
                    continue
                if self.paused:
                    self.paused = False
                    self.log("resumed")
                    pacer.rebase()
                    late = 0.0
                hand = self.feed.frame(self._input_t)
                act.tick(hand)
                self._input_t += dt
                self._lateness[self._n_ticks % len(self._lateness)] = late
                self._n_ticks += 1
                self._publish(act.world, hand)
                if n % status_every == 0:
                    self.status = act.status()
                if n % plot_every == 0:
                    st = self.status
                    self.plots.append(
                        float(st.get("t_s", 0.0)),
                        float(st.get("gripper_error_m", 0.0)),
                        float(st.get("interaction_force_n", 0.0)),
                    )
                n += 1
            self.status = act.status()
        finally:
            self._activity = None

    def _publish(self, world: World, hand: HandFrame | None) -> None:
        self._seq += 1
        tracked = hand is not None and hand.tracked
        self.snapshot = snapshot_of(self.table, world.m, world.d, self._seq, tracked)

    def _drain(self, act: Activity | None) -> None:
        while True:
            try:
                cmd = self.commands.get_nowait()
            except queue.Empty:
                return
            self._handle(cmd, act)

    def _handle(self, cmd: Command, act: Activity | None) -> None:
        """Apply one command in the loop thread; refusals go to the timeline."""
        phase, who = self.phase, cmd.source
        reason = str(cmd.args.get("reason") or f"by the {who}")
        if cmd.kind == "end_session":
            self._ended_reason = reason
            if act is not None and phase == "round":
                self._abort_reason = f"session ended: {reason}"
                act.abort(f"session ended: {reason}")
                self._record_after_abort(act)
            raise _Stop
        if cmd.kind == "set_input":
            feed = cmd.args.get("feed")
            if isinstance(feed, HandFeed):
                old, self.feed = self.feed, feed
                if old.source is not self.gizmo:
                    old.close()
                self.log(f"hand input: {feed.label} (by the {who})")
            return
        if cmd.kind == "skip_practice":
            if phase == "practice":
                self._skip_practice = True
                self.log(f"practice skipped by the {who}")
            else:
                self.log(f"skip practice refused: not in the practice ({phase})", "warning")
            return
        if cmd.kind == "start_round":
            if phase == "ready" or (phase == "practice" and who != "participant"):
                self._start_requested = True
                self.log(f"round start requested by the {who}")
            else:
                self.log(f"start round refused: the session is in {phase}", "warning")
            return
        if cmd.kind in ("abort_round", "repeat_round"):
            if phase == "round" and act is not None:
                self._abort_reason = f"{'repeated' if cmd.kind == 'repeat_round' else 'aborted'}: {reason}"
                self._repeat_requested = cmd.kind == "repeat_round"
                act.abort(reason)
                self.log(f"round {self.round_index} {self._abort_reason}")
            else:
                self.log(f"{cmd.kind.replace('_', ' ')} refused: no round is running ({phase})", "warning")
            return
        if cmd.kind == "mark_failure":
            if phase == "round" and act is not None:
                self.marked_failures += 1
                mark = getattr(act, "mark_failure", None)
                if callable(mark):
                    mark(reason)
                self.log(f"failure marked by the {who} in round {self.round_index} ({self.marked_failures})")
            else:
                self.log(f"mark failure refused: no round is running ({phase})", "warning")
            return
        if cmd.kind == "answers":
            self.log(f"answers refused: no questionnaire is open ({phase})", "warning")
            return
        self.log(f"unknown command {cmd.kind!r} from the {who} ignored", "warning")

    def _record_after_abort(self, act: Activity) -> None:
        if self._open_attempt is None:
            return
        k, attempt = self._open_attempt
        result = act.result()
        outcome: dict[str, Any] = dict(result) if isinstance(result, dict) else {}
        outcome.update({"success": False, "aborted": self._abort_reason})
        outcome.setdefault("reason", self._abort_reason)
        if self.marked_failures:
            outcome["marked_failures"] = self.marked_failures
        self._record(k, attempt, outcome)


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
        table: GeomTable,
        make_round: RoundFactory,
        cfg: SessionConfig,
        max_sessions: int = 4,
    ) -> None:
        if max_sessions < 1:
            raise ValueError(f"max_sessions: {max_sessions} must be >= 1")
        self.store = store
        self.study = store.config
        self.table = table
        self.make_round = make_round
        self.cfg = cfg
        self.max_sessions = max_sessions
        self._sessions: dict[str, Session] = {}
        self._lock = threading.Lock()
        self.notices: collections.deque[tuple[float, str, str]] = collections.deque(maxlen=300)

    def notice(self, text: str, level: str = "info") -> None:
        self.notices.append((time.time(), level, text))

    def _session_event(self, s: Session, ev: Event) -> None:
        if ev.level != "info":
            self.notice(f"{s.id}: {ev.text.splitlines()[0]}", ev.level)

    def sessions(self) -> list[Session]:
        with self._lock:
            return list(self._sessions.values())

    def get(self, code: str) -> Session | None:
        with self._lock:
            return self._sessions.get(code)

    def create_participant(self, code: str) -> str:
        """Create a participant in the store (StoreError names what is wrong); returns the code."""
        p = self.store.create_participant(code)
        p.close()
        self.notice(f"participant {code} created")
        return code

    def join(self, code: str) -> Session:
        """The session of ``code``: the running one (a reload), or a new one resumed at next_round()."""
        code = code.strip()
        with self._lock:
            s = self._sessions.get(code)
            if s is not None and (s.live or s.phase == "done"):
                return s
            if s is not None and s.phase == "ended":
                raise JoinError("This session was ended by the experimenter. Please ask the experimenter.")
            if s is not None and s.alive:
                raise JoinError("Your session is stopping; please try again in a moment.")
            live = sum(1 for x in self._sessions.values() if x.live)
            if live >= self.max_sessions:
                self.notice(
                    f"join refused for {code!r}: {live} sessions running (limit {self.max_sessions})",
                    "warning",
                )
                raise JoinError("The study is full right now. Please wait a moment and try again.")
            try:
                participant = self.store.open_participant(code)
            except StoreError as exc:
                self.notice(f"join refused for {code!r}: {exc}", "warning")
                raise JoinError("This code is not valid. Please check it with the experimenter.") from None
            try:
                s = Session(
                    participant, self.study, self.table, self.make_round, self.cfg, self._session_event
                )
            except Exception:
                participant.close()
                raise
            self._sessions[code] = s
        s.log(
            "session created"
            + (f" (resuming at round {participant.next_round()})" if participant.next_round() else "")
        )
        s.start()
        return s

    def stop_all(self, timeout_s: float = 2.0) -> None:
        """End every session and wait for their loops."""
        for s in self.sessions():
            if s.alive:
                s.submit(Command("end_session", "server", {"reason": "the server stopped"}))
        for s in self.sessions():
            s.join(timeout_s)


def list_participants(store: StudyStore) -> list[dict[str, Any]]:
    """Codes in the store with their progress (answered rounds, next round), for the dashboard."""
    from study.store import SESSION_FILE, load_session

    out = []
    for pid in store.participants():
        try:
            data = load_session(Path(store.study_dir) / pid / SESSION_FILE)
            prog = data.get("progress", {})
            out.append(
                {
                    "code": pid,
                    "answered": prog.get("answered"),
                    "next_round": prog.get("next_round"),
                    "rounds": len(data["rounds"]),
                }
            )
        except StoreError as exc:
            out.append({"code": pid, "error": str(exc)})
    return out
