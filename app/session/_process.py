"""A participant's run in its own process: :class:`RunProcess` (the parent's handle) and the child's loop.

Why a process: every session in one server process shares one GIL, so past ~4 participants every
participant's physics and view degrade together (issue 17). Here each session's
:class:`~app.session.ParticipantRun` (the one owner of its World) runs in the main thread of its own
process; the parent (the web front) only relays inputs and shows what the child publishes.

The child opens the participant (its store lock lives and dies with the process), builds the run with
a :class:`~app.session.FeedDriver` over its own :class:`~app.hand.gizmo.GizmoSource` and a
:class:`~app.session.QueuedAnswers`, and runs it; a reader thread applies what the parent sends (a
command, a hand pose, answers, a hand input to open, whether a page is attached). The run's ``on_tick``
sends a snapshot ``publish_hz`` times a second on average (on the control ticks: at 100 Hz control,
60 Hz is 2, 2, 1 ticks apart; at once when the phase, round, status cue or anything a page shows
changes), and only then draws the scene (:meth:`SceneVisuals.frame`): the World is read in its owner's
thread. The parent's scene worker pushes each snapshot as it arrives (``SceneWorker.kick``). Events
go as they happen; the pacer's lateness every 0.25 s.

Transport: one ``multiprocessing`` Pipe per session carrying pickled tuples. A snapshot with its scene
is ~4 kB; measured (``python -m bench web``) a send + receive costs tens of microseconds, below the
scene worker's per-frame cost, so shared memory would save nothing measurable; a pipe also tells the
parent at once when the child dies (end of file), which a shared-memory ring cannot.

A child that dies (a crash, a kill) ends only its session: the parent's reader sees the pipe close and
publishes the last snapshot as ``failed``; the participant resumes with the same code, at the first
round without answers, as after a server kill (the killed attempt's file stays for ``salvage``).

Start method: ``forkserver`` with this module preloaded (a new session forks a clean, single-threaded
process that already imported MuJoCo, Pinocchio and the numba kernels: ~0.1 s instead of ~3 s with
``spawn``), ``spawn`` where there is no forkserver. The round factory must be picklable (a module-level
function or a ``functools.partial`` of one).
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import itertools
import multiprocessing
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.hand.gizmo import GizmoSource
from app.hand.sources import open_source
from app.handover.participant import default_hand_start
from app.session._answers import QueuedAnswers
from app.session._hands import FeedDriver
from app.session._run import Command, Event, ParticipantRun, RoundFactory, RunConfig, RunSnapshot
from app.sim.visuals import SceneVisuals
from study.config import StudyConfig
from study.questionnaire import Questionnaire
from study.store import StoreError, StudyStore

__all__ = ["RelayedGizmo", "RunProcess", "SessionSpec", "next_due", "process_context"]

#: The spec of the page's own mouse controls (the parent's gizmo, relayed) among hand inputs.
GIZMO_INPUT = "gizmo"
_LATENESS_EVERY_S = 0.25
_KEEP_LATENESS = 8192


@dataclass(frozen=True)
class SessionSpec:
    """What a child needs to run one participant: the study (as a dict), where the store is, the
    participant, the run's configuration, the round factory (None: the RoundRunner), whether the run
    holds while no page is attached, the snapshot rate (Hz) towards the parent, and the scene's look
    (the parent's ``SceneVisuals.look``: the child's frames must have the parent's rows)."""

    study: dict[str, Any]
    data_root: str
    participant_id: str
    cfg: RunConfig
    make_round: RoundFactory | None = None
    pause_when_detached: bool = True
    publish_hz: float = 0.0
    look: str = "iss"


def next_due(due: float, now: float, period: float) -> float:
    """When the snapshot after the one sent at ``now`` (s) is due, the last one having been due at
    ``due``: a period after ``due``, so that the rate holds on average (on a 10 ms control grid 60 Hz is
    2, 2, 1 ticks apart; "at least a period after the last" would give 50 Hz), but never more than a
    period from ``now`` (a change sent early), and after a stall of more than a period a period from
    ``now`` (no burst; a shorter one may send one frame early)."""
    nxt = due + period
    return now + period if nxt <= now - period else min(nxt, now + period)


def process_context() -> Any:
    """The multiprocessing context of session processes (module docs: forkserver, else spawn)."""
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload([__name__])
        return ctx
    return multiprocessing.get_context("spawn")


# ---- the parent's side -------------------------------------------------------------------------------
class RelayedGizmo(GizmoSource):
    """The page's gizmo in the parent: every push also goes to the child (``sink(p, q, grab)``); the
    child's resets (a new round moves the hand to its start) come back through :meth:`mirror`."""

    def __init__(self, sink: Callable[[np.ndarray, np.ndarray, float], None], **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._sink = sink

    def _relay(self) -> None:
        f = self.current()
        self._sink(f.p_world_palm, f.q_world_palm, float(f.grab if self.mode == "power" else f.pinch))

    def push_pose(self, p_world_palm: Any, q_world_palm: Any) -> Any:
        out = super().push_pose(p_world_palm, q_world_palm)
        self._relay()
        return out

    def push_grasp(self, grasp: float) -> Any:
        out = super().push_grasp(grasp)
        self._relay()
        return out

    def push(self, p_world_palm: Any = None, q_world_palm: Any = None, grasp: float | None = None) -> Any:
        out = super().push(p_world_palm, q_world_palm, grasp)
        self._relay()
        return out

    def mirror(self, p: np.ndarray, q: np.ndarray, grab: float) -> None:
        """The child reset its gizmo: follow it (not sent back)."""
        super().reset(p, q, grab)


class _Answers:
    """The questionnaire's answers, relayed: ``put`` as :class:`QueuedAnswers` has it."""

    interactive = True

    def __init__(self, send: Callable[[tuple[Any, ...]], Any]) -> None:
        self._send = send

    def put(self, round_index: int, answers: Any) -> None:
        self._send(("answers", int(round_index), dict(answers)))


class RunProcess:
    """A participant's run in a child process, seen from the parent (module docs).

    ``on_snapshot(snap)`` and ``on_event(event)`` are called in the parent's reader thread.
    ``wait_ready()`` raises :class:`StoreError` when the child could not open the participant.
    """

    def __init__(
        self,
        spec: SessionSpec,
        on_snapshot: Callable[[RunSnapshot], None] | None = None,
        on_event: Callable[[Event], None] | None = None,
        ctx: Any = None,
    ) -> None:
        self.spec = spec
        self.id = spec.participant_id
        self._on_snapshot = on_snapshot
        self._on_event = on_event
        self._send_lock = threading.Lock()
        self._ready = threading.Event()
        self._replies: dict[int, str | None] = {}
        self._reply_cv = threading.Condition()
        self._requests = itertools.count(1)
        self._late = np.zeros(_KEEP_LATENESS)
        self._n_late = 0
        self.dropped_s = 0.0
        self.start_error: str | None = None
        self.exit_reason: str | None = None
        self.n_rounds = 0
        self.questionnaire: Questionnaire | None = None
        self.uses_gizmo = True
        self.snapshot: RunSnapshot | None = None
        self.events: collections.deque[Event] = collections.deque(maxlen=500)
        cfg = spec.cfg
        self.gizmo = RelayedGizmo(
            self._send_hand, side=cfg.hand_side, p_world_palm=default_hand_start("r2h").p_world_palm
        )
        self.answers = _Answers(self._send)
        ctx = ctx or process_context()
        self._conn, child_conn = ctx.Pipe(duplex=True)
        self.process = ctx.Process(target=_child_main, args=(child_conn, spec), name=f"session-{self.id}")
        self.process.daemon = True
        self.process.start()
        child_conn.close()
        self._reader = threading.Thread(target=self._read, name=f"relay-{self.id}", daemon=True)
        self._reader.start()

    # ---- to the child (any thread) ------------------------------------------------------------------
    def _send(self, msg: tuple[Any, ...]) -> bool:
        with self._send_lock:
            try:
                self._conn.send(msg)
                return True
            except (OSError, ValueError):  # the child is gone; the reader reports it
                return False

    def _send_hand(self, p: np.ndarray, q: np.ndarray, grab: float) -> None:
        self._send(("hand", p, q, grab))

    def submit(self, cmd: Command) -> None:
        """A command for the run's loop (``set_hand`` is :meth:`use_input`)."""
        self._send(("cmd", cmd))

    def set_attached(self, attached: bool) -> None:
        self._send(("attached", bool(attached)))

    def use_input(self, spec: str, label: str, source: str, timeout_s: float = 5.0) -> str | None:
        """Drive the hand with the input ``spec`` (``"gizmo"``: the page's mouse controls; else a
        recording or device the child opens); returns None, or why it could not be opened."""
        rid = next(self._requests)
        if not self._send(("input", rid, spec, label, source)):
            return "the session has ended"
        end = time.monotonic() + timeout_s
        with self._reply_cv:
            while rid not in self._replies:
                left = end - time.monotonic()
                if left <= 0 or not self.alive:
                    return "the session did not answer"
                self._reply_cv.wait(min(left, 0.1))
            return self._replies.pop(rid)

    # ---- state ----------------------------------------------------------------------------------------
    def wait_ready(self, timeout_s: float = 60.0) -> None:
        """Wait until the child runs (raises StoreError / RuntimeError when it did not start)."""
        if not self._ready.wait(timeout_s):
            self.kill()
            raise RuntimeError(f"{self.id}: the session process did not start within {timeout_s:.0f} s")
        if self.start_error is not None:
            raise StoreError(self.start_error)

    @property
    def pid(self) -> int | None:
        return self.process.pid

    @property
    def alive(self) -> bool:
        return self.process.is_alive() and self.exit_reason is None

    @property
    def ticks(self) -> int:
        """Control ticks the child's pacer reported so far."""
        return self._n_late

    def lateness_s(self, last: int | None = None) -> np.ndarray:
        """The child's pacer lateness (s) of its latest ticks (``last`` of them; None: all kept)."""
        cap = len(self._late)
        n = min(self._n_late, cap) if last is None else min(last, self._n_late, cap)
        idx = np.arange(self._n_late - n, self._n_late) % cap
        return self._late[idx].copy()

    def join(self, timeout_s: float | None = None) -> None:
        self.process.join(timeout_s)
        self._reader.join(0.5 if timeout_s is None else min(timeout_s, 0.5))

    def kill(self) -> None:
        """End the child at once (it loses only what its store had not made durable)."""
        if self.process.is_alive():
            self.process.kill()

    # ---- from the child (reader thread) --------------------------------------------------------------
    def _read(self) -> None:
        while True:
            try:
                msg = self._conn.recv()
            except (EOFError, OSError):
                break
            except Exception as exc:  # noqa: BLE001 - a message we cannot read ends the relay, not the parent
                self._event(Event(time.time(), f"relay: unreadable message from the session: {exc}", "error"))
                break
            kind = msg[0]
            if kind == "snap":
                _, snap, uses_gizmo = msg
                self.uses_gizmo = bool(uses_gizmo)
                self.snapshot = snap
                if self._on_snapshot is not None:
                    self._on_snapshot(snap)
            elif kind == "gizmo":
                _, p, q, grab = msg
                self.gizmo.mirror(p, q, grab)
            elif kind == "late":
                _, late, dropped = msg
                for v in late:
                    self._late[self._n_late % len(self._late)] = v
                    self._n_late += 1
                self.dropped_s = float(dropped)
            elif kind == "event":
                self._event(msg[1])
            elif kind == "reply":
                with self._reply_cv:
                    self._replies[msg[1]] = msg[2]
                    self._reply_cv.notify_all()
            elif kind == "ready":
                info = msg[1]
                self.n_rounds = int(info["n_rounds"])
                self.questionnaire = info["questionnaire"]
                self.snapshot = info["snapshot"]
                self._ready.set()
            elif kind == "error":
                self.start_error = str(msg[1])
                self._ready.set()
            elif kind == "exit":
                self.exit_reason = "finished"
        self._conn.close()
        self.process.join(5.0)
        if not self._ready.is_set():
            self.start_error = (
                self.start_error or f"the session process ended (exit code {self.process.exitcode})"
            )
            self._ready.set()
            return
        if self.exit_reason is None:
            self.exit_reason = f"exit code {self.process.exitcode}"
            snap = self.snapshot
            why = (
                f"the session's process stopped unexpectedly ({self.exit_reason}); "
                "the participant resumes with the same code"
            )
            self._event(Event(time.time(), why, "error"))
            if snap is not None and snap.live:
                failed = dataclasses.replace(snap, seq=snap.seq + 1, phase="failed", error=why, paused=False)
                self.snapshot = failed
                if self._on_snapshot is not None:
                    self._on_snapshot(failed)

    def _event(self, ev: Event) -> None:
        self.events.append(ev)
        if self._on_event is not None:
            self._on_event(ev)


# ---- the child's side ---------------------------------------------------------------------------------
def _child_main(conn: Any, spec: SessionSpec) -> None:
    """The session process: open the participant, run it, relay (module docs)."""
    lock = threading.Lock()

    def send(msg: tuple[Any, ...]) -> None:
        # the parent gone: the run ends on its own (the reader ends the session)
        with lock, contextlib.suppress(OSError, ValueError):
            conn.send(msg)

    try:
        study = StudyConfig.from_dict(spec.study, "session")
        store = StudyStore(Path(spec.data_root), study)
        participant = store.open_participant(spec.participant_id)
    except (StoreError, ValueError, OSError) as exc:
        send(("error", str(exc)))
        conn.close()
        return
    cfg = spec.cfg
    gizmo = GizmoSource(side=cfg.hand_side, p_world_palm=default_hand_start("r2h").p_world_palm)
    answers = QueuedAnswers()
    attached = threading.Event()
    mouse = FeedDriver(gizmo, "gizmo", owns_source=False)
    period = 1.0 / spec.publish_hz if spec.publish_hz > 0 else 0.0
    state: dict[str, Any] = {"due": -1.0, "key": None, "resets": gizmo.resets, "late_t": 0.0, "late_n": 0}
    holder: list[ParticipantRun] = []
    visuals: list[SceneVisuals] = []

    def on_tick(snap: RunSnapshot) -> None:
        run = holder[0]
        now = time.monotonic()
        st = snap.status
        key = (
            snap.phase, snap.round_index, snap.attempt, snap.paused, snap.answered, snap.marked_failures,
            snap.answer_error, snap.error, snap.hand, snap.hand_tracked, snap.onboarded, snap.ended_reason,
            snap.onboarding_error, st.get("cue"), st.get("state"), snap.last_outcome is None,
        )  # fmt: skip
        if gizmo.resets != state["resets"]:
            state["resets"] = gizmo.resets
            f = gizmo.current()
            send(("gizmo", f.p_world_palm, f.q_world_palm, float(f.grab)))
        if key != state["key"] or now >= state["due"] - 1e-3:
            state["key"] = key
            state["due"] = next_due(state["due"], now, period)
            frame = visuals[0].frame(run.world.m, run.world.d, snap.seq, snap.hand_tracked, run.clock.now())
            hand = run.hand
            uses = isinstance(hand, FeedDriver) and hand.source is gizmo
            send(("snap", dataclasses.replace(snap, scene=frame), uses))
        if now - state["late_t"] >= _LATENESS_EVERY_S:
            _send_lateness(run, state, send)
            state["late_t"] = now

    def on_event(ev: Event) -> None:
        send(("event", ev))

    try:
        run = ParticipantRun(
            participant,
            cfg,
            mouse,
            answers,
            make_round=spec.make_round,
            hold=(lambda: not attached.is_set()) if spec.pause_when_detached else None,
            on_event=on_event,
            on_tick=on_tick,
        )
    except Exception as exc:  # noqa: BLE001 - reported to the parent, which ends the session
        participant.close()
        send(("error", f"{type(exc).__name__}: {exc}"))
        conn.close()
        return
    holder.append(run)
    visuals.append(SceneVisuals.from_model(run.world.m, spec.look))  # type: ignore[arg-type]
    first = run.snapshot
    scene = visuals[0].frame(run.world.m, run.world.d, first.seq, first.hand_tracked, run.clock.now())
    first = dataclasses.replace(first, scene=scene)
    send(("ready", {"n_rounds": run.n_rounds, "questionnaire": participant.questionnaire, "snapshot": first}))

    def read() -> None:
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                run.submit(Command("end_session", "server", {"reason": "the server stopped"}))
                return
            kind = msg[0]
            try:
                if kind == "hand":
                    _, p, q, grab = msg
                    gizmo.push(p, q, grab)
                elif kind == "cmd":
                    run.submit(msg[1])
                elif kind == "answers":
                    answers.put(msg[1], msg[2])
                elif kind == "attached":
                    (attached.set if msg[1] else attached.clear)()
                elif kind == "input":
                    _, rid, spec_, label, who = msg
                    send(("reply", rid, _use_input(run, mouse, spec_, label, who)))
            except Exception as exc:  # noqa: BLE001 - one bad message must not end the session
                send(("event", Event(time.time(), f"relay: {kind} refused: {exc}", "warning")))

    threading.Thread(target=read, name="relay", daemon=True).start()
    try:
        run.run(raise_errors=False)
    except BaseException:  # noqa: BLE001 - the run records its own errors; this is a last resort
        send(("event", Event(time.time(), traceback.format_exc(limit=4), "error")))
    final = run.snapshot
    send(("snap", final, False))
    _send_lateness(run, state, send)
    send(("exit",))
    with lock:
        conn.close()


def _use_input(run: ParticipantRun, mouse: FeedDriver, spec: str, label: str, who: str) -> str | None:
    """Open ``spec`` in this process and hand it to the run; None, or why it failed."""
    if spec == GIZMO_INPUT:
        driver = FeedDriver(mouse.source, "gizmo", owns_source=False)
    else:
        try:
            driver = FeedDriver(open_source(spec), label)
        except (ValueError, OSError) as exc:
            return str(exc)
    run.submit(Command("set_hand", who, {"driver": driver}))
    return None


def _send_lateness(
    run: ParticipantRun, state: dict[str, Any], send: Callable[[tuple[Any, ...]], None]
) -> None:
    pacer = run.pacer
    new = pacer.ticks - state["late_n"]
    state["late_n"] = pacer.ticks
    if new > 0:
        send(("late", pacer.lateness_s(new), float(pacer.dropped_s)))
