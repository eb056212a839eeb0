"""The hand port of a participant's run: who moves the iCub hand.

A :class:`HandDriver` is asked, at the start of every activity (practice, the wait before a round,
a round), where the hand should start (``begin``), then for one HandFrame per control tick
(``frame``). Drivers:

Every live or recorded frame's palm is clamped to the hand's workspace (``HAND_WORKSPACE``) before it
reaches physics; a non-finite one counts as untracked.

- :class:`FeedDriver`: a hand source. Live sources (the browser's gizmo, a Leap, webcam landmarks)
  give their newest frame; the gizmo's target is rate-limited (``GIZMO_MAX_SPEED_M_S``,
  ``GIZMO_MAX_TURN_RAD_S``): a mouse drag can jump the target tens of cm between two page frames,
  and the palm's stiff weld (20 ms) would then rush at metres a second into the floating bar and
  knock it away; a hand moves no faster than a person reaching. A recording replays by the round's
  sim time from its first frame (no hand before it, the last frame held after it), restarting with
  each round; outside rounds it loops on the run's input clock. A gizmo is moved to each activity's
  start pose and grab, so that nothing of one round's hand (a closed fist) carries over into the next.
- :class:`VirtualDriver`: the reactive virtual participant (:mod:`app.handover.participant`), one per
  round, seeded with the round's seed; its parameters are drawn once per participant.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict, dataclass
from typing import Any, Literal, Protocol

import numpy as np

from app.hand.frame import HandFrame, sample_track
from app.hand.gizmo import GizmoSource, slerp
from app.hand.source import HandSource, LiveHandSource
from app.handover.config import Task
from app.handover.participant import (
    HAND_WORKSPACE,
    HandStart,
    ParticipantParams,
    Variant,
    VirtualParticipant,
    WorldView,
    default_hand_start,
)
from study import seeds

__all__ = ["ActivityContext", "FeedDriver", "HandDriver", "HandStart", "VirtualDriver", "hand_params"]

ActivityKind = Literal["practice", "ready", "round"]


@dataclass(frozen=True)
class ActivityContext:
    """What starts now: its kind, the round's task, index, attempt and seed (None outside rounds),
    and the task's default hand start (``start``)."""

    kind: ActivityKind
    task: Task | None
    round_index: int | None
    attempt: int | None
    seed: int | None
    start: HandStart


class HandDriver(Protocol):
    """The participant's hand as the run sees it (module docs). ``label`` names it for the logs."""

    label: str

    def begin(self, ctx: ActivityContext) -> HandStart | None:
        """An activity starts; returns where the hand starts (None: where it is)."""
        ...

    def frame(self, view: WorldView) -> HandFrame | None:
        """The hand for this tick (None: no input yet, the hand holds its last target)."""
        ...

    def info(self) -> dict[str, Any]:
        """What to write into a round's ``/meta.hand``."""
        ...

    def close(self) -> None: ...


_LO, _HI = (np.asarray(c, dtype=float) for c in HAND_WORKSPACE)

#: Fastest the mouse-driven palm target moves (m/s, world) and turns (rad/s). A person's reach peaks
#: near 1 m/s; measured on 12 drags that jump past the floating bar and back (tests/test_gizmo_rate.py's
#: shape): unlimited, 8 knocked the bar away and 4 held; 1 m/s: 2 knocked, 9 held; 0.7 m/s: none, 11.
GIZMO_MAX_SPEED_M_S = 0.7
GIZMO_MAX_TURN_RAD_S = 3.0


def _bounded(f: HandFrame | None) -> HandFrame | None:
    """The frame with its palm inside the hand's workspace (every input is bounded before physics)."""
    if f is None or not f.tracked:
        return f
    p = f.p_world_palm
    if np.all(p >= _LO) and np.all(p <= _HI):
        return f
    if not np.all(np.isfinite(p)):
        return dataclasses.replace(f, tracked=False)
    return dataclasses.replace(f, p_world_palm=np.minimum(np.maximum(p, _LO), _HI))


class FeedDriver:
    """A hand source as a driver (module docs). ``owns_source``: close the source with the driver."""

    def __init__(self, source: HandSource, label: str, owns_source: bool = True) -> None:
        self.source = source
        self.label = label
        self.owns_source = owns_source
        self.live = isinstance(source, LiveHandSource)
        self._frames: list[HandFrame] = []
        self._i = 0
        self._t0 = 0.0
        self._duration = 0.0
        self._offset = 0.0
        self._last_t = 0.0
        self._in_round = False
        self._cmd: HandFrame | None = None  # the rate-limited gizmo target last given (see frame)
        self._cmd_t = 0.0
        source.open()
        if not self.live:
            self._frames = list(source)
            if not self._frames:
                raise ValueError(f"{label}: the recording has no frames")
            self._t0 = self._frames[0].t_s
            self._duration = max(self._frames[-1].t_s - self._t0, 1e-9)

    @property
    def gizmo(self) -> GizmoSource | None:
        """The source when it is a gizmo (the browser's mouse controls)."""
        return self.source if isinstance(self.source, GizmoSource) else None

    def begin(self, ctx: ActivityContext) -> HandStart | None:
        self._in_round = ctx.kind == "round"
        g = self.gizmo
        if g is not None:
            if ctx.kind == "practice":
                return None  # the practice starts where the hand is
            g.reset(ctx.start.p_world_palm, ctx.start.q_world_palm, ctx.start.grab)
            self._cmd = None  # the hand starts there (teleported), no travel
            return ctx.start
        if not self.live and ctx.kind == "round":
            self._offset, self._last_t, self._i = 0.0, 0.0, 0  # a recording restarts with the round
            first = next((f for f in self._frames if f.tracked), self._frames[0])
            return HandStart(first.p_world_palm, first.q_world_palm, float(first.grab))
        return None

    def frame(self, view: WorldView) -> HandFrame | None:
        if self.live:
            f = _bounded(self.source.latest())  # type: ignore[attr-defined]
            return self._rate_limited(f, view.t_s) if self.gizmo is not None else f
        if self._in_round:  # by the round's time, as recorded
            if view.t_s < self._t0:
                return None
            f, self._i = sample_track(self._frames, view.t_s, self._i)
            return _bounded(f)
        if view.t_s < self._last_t:  # a new activity: the input clock keeps running
            self._offset += self._last_t
        self._last_t = view.t_s
        t = self._t0 + math.fmod(self._offset + view.t_s, self._duration)
        if t < self._frames[self._i].t_s:
            self._i = 0  # the loop wrapped around
        f, self._i = sample_track(self._frames, t, self._i)
        return _bounded(f)

    def _rate_limited(self, f: HandFrame | None, t_s: float) -> HandFrame | None:
        """The gizmo's frame with its palm moved from the last target given by at most the speed and
        turn limits over the sim time since (s); a new activity's clock (t going back) starts afresh."""
        if f is None or not f.tracked:
            return f
        prev, dt = self._cmd, t_s - self._cmd_t
        self._cmd_t = t_s
        if prev is None or dt < 0.0:
            self._cmd = f
            return f
        p, q = f.p_world_palm, f.q_world_palm
        step = p - prev.p_world_palm
        dist, reach = float(np.linalg.norm(step)), GIZMO_MAX_SPEED_M_S * dt
        if dist > reach:
            p = prev.p_world_palm + step * (reach / dist)
        d = min(1.0, abs(float(q @ prev.q_world_palm)))
        angle, turn = 2.0 * math.acos(d), GIZMO_MAX_TURN_RAD_S * dt
        if angle > turn:
            q = slerp(prev.q_world_palm, q, turn / angle)
        if p is not f.p_world_palm or q is not f.q_world_palm:
            f = dataclasses.replace(f, p_world_palm=p, q_world_palm=q)
        self._cmd = f
        return f

    def info(self) -> dict[str, Any]:
        return {"source": self.label}

    def close(self) -> None:
        if self.owns_source:
            self.source.close()


def hand_params(study_seed: int, participant_id: str, variant: Variant = "normal") -> ParticipantParams:
    """The virtual person's hand parameters: one draw per participant (stream ``hand``)."""
    return ParticipantParams.sample(seeds.rng(seeds.stream_seed(study_seed, participant_id, "hand")), variant)


class VirtualDriver:
    """The reactive virtual participant (module docs); no hand outside rounds."""

    def __init__(self, params: ParticipantParams) -> None:
        self.params = params
        self.label = f"virtual:{params.variant}"
        self._vp: VirtualParticipant | None = None

    def begin(self, ctx: ActivityContext) -> HandStart | None:
        if ctx.kind != "round" or ctx.task is None or ctx.seed is None:
            self._vp = None
            return None
        self._vp = VirtualParticipant(ctx.task, self.params, rng=seeds.rng(ctx.seed))
        p, q, _ = self._vp.start_pose()
        return HandStart(p, q, default_hand_start(ctx.task).grab)

    def frame(self, view: WorldView) -> HandFrame | None:
        return None if self._vp is None else self._vp.frame(view)

    def info(self) -> dict[str, Any]:
        return {"source": self.label, **asdict(self.params)}

    def close(self) -> None:
        self._vp = None
