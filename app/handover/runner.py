"""One handover round: the World, the FSM, the controllers, a hand input and the recorder, in one loop.

The runner owns its World. ``tick(hand)`` advances one control period (``control_dt_s``): it applies
the latest HandFrame, builds the FSM's observation, applies the FSM's commands, computes the robot's
wrench (impedance control during transfer, the pose controller otherwise), steps the physics
``substeps`` times and logs. Live rounds call ``tick`` from a wall-clock-paced loop (app/web);
headless replay calls it as fast as possible (``run_headless``). The same inputs give the same log.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np

from app.control.gains import BEHAVIORS, load_gains
from app.control.impedance import Actuation, ControlOutput, ImpedanceController
from app.control.model import RobotModel, RobotState
from app.hand.frame import HandFrame, sample_track
from app.hand.retarget import RetargetConfig, synergy_fingers
from app.handover import _kernels
from app.handover.config import TASKS, ConfigError, HandoverConfig, Task
from app.handover.fsm import PHASE, Commands, HandoverFSM, Observation, State
from app.handover.motion import PoseMotion
from app.handover.participant import (
    GRASP_IN_PALM,
    HAND_GRIP_ON_BAR,
    WorldView,
    default_hand_start,
    hand_reach,
)
from app.sim import foxglove
from app.sim.scene import SceneConfig
from app.sim.world import GRIPPER_CLOSED_RAD, GRIPPER_OPEN_RAD, World
from app.transforms import F64, mat_from_quat, quat_from_rpy
from study import messages as msg
from study.recorder import RoundRecorder

#: The hand closer than this (m) to the gripper's remaining way to the handover point stops the approach;
#: it goes on once the hand is further than ``UNBLOCK_M`` (hysteresis: no stop-and-go at the edge).
BLOCK_M = 0.12
UNBLOCK_M = 0.16


class HandDriver(Protocol):
    """Gives the hand for a control step: a recorded track or a reactive virtual participant."""

    def frame(self, view: WorldView) -> HandFrame | None:
        """The HandFrame at ``view.t_s`` (None = no new input)."""
        ...


class TrackDriver:
    """Replays a HandFrame track by simulation time (zero-order hold)."""

    def __init__(self, frames: Sequence[HandFrame]) -> None:
        if not frames:
            raise ValueError("track: no frames")
        self.frames = list(frames)
        self._i = 0

    def frame(self, view: WorldView) -> HandFrame | None:
        """The latest frame at or before the view's time."""
        if view.t_s < self.frames[0].t_s:
            return None
        fr, self._i = sample_track(self.frames, view.t_s, self._i)
        return fr


@dataclass
class _Log:
    """Decimation of the recorder channels (every n-th control step)."""

    controller: int = 1  # /controller at the control rate (100 Hz by default)
    state: int = 2  # /robot, /object, /hand, /tf at 50 Hz with the default 100 Hz control


def stage_round(
    world: World, task: Task, cfg: HandoverConfig, hand_start: tuple[F64, F64] | None = None
) -> None:
    """Put ``world`` in the start state of a round of ``task`` (time 0): the robot at its start pose,
    gripper closed and arm locked, the bar floating at its pick-up point (r2h) or held by the hand
    (h2r, collab), the hand at ``hand_start`` (default :func:`default_hand_start`), all at rest."""
    w, poses = world, cfg.poses
    w.reset()
    p0, q0 = poses.base("start")
    w.set_robot_pose(p0, q0, np.zeros(2))
    w.set_arm_locked(True)
    # the robot starts with its gripper closed and without the object (paper, section 3.3)
    w.set_finger_angle(GRIPPER_CLOSED_RAD)
    start = default_hand_start(task)
    hp, hq = hand_start if hand_start else (start.p_world_palm, start.q_world_palm)
    w.set_hand_pose(hp, hq)
    if task == "r2h":
        w.set_bar_pose(np.array(poses.object_bar), np.array([1.0, 0, 0, 0]))
        w.set_hand_fingers(np.zeros(11))
    else:
        w.set_hand_fingers(synergy_fingers(1.0, 0.0, RetargetConfig()))
        # the bar in the hand's grasp, its upper half in the palm
        b = hp + mat_from_quat(hq) @ GRASP_IN_PALM
        bar_c = b - np.array([0.0, 0.0, HAND_GRIP_ON_BAR])
        w.set_bar_pose(bar_c, np.array([1.0, 0, 0, 0]))
        w.hold_bar_in_hand()
    w.forward()


class RoundRunner:
    """A round of ``task`` with ``behavior``; implements the session's Activity protocol.

    ``world`` (default: a new one at ``cfg.physics_dt_s``) is reset for the round; its physics step
    must be ``cfg.physics_dt_s`` (ConfigError otherwise). ``recorder`` is written to, never closed
    here: its owner closes it once the round is finished.
    """

    def __init__(
        self,
        task: str,
        behavior: str,
        cfg: HandoverConfig | None = None,
        world: World | None = None,
        recorder: RoundRecorder | None = None,
        hand_start: tuple[F64, F64] | None = None,
        log_every: _Log | None = None,
    ) -> None:
        if task not in TASKS:
            raise ValueError(f"task: unknown {task!r}; choose one of {', '.join(TASKS)}")
        if behavior not in BEHAVIORS:
            raise ValueError(f"behavior: unknown {behavior!r}; choose one of {', '.join(BEHAVIORS)}")
        self.task: Task = task
        self.behavior = behavior
        self.cfg = (cfg or HandoverConfig()).validated()
        self.world = world or World(SceneConfig(physics_dt_s=self.cfg.physics_dt_s))
        if abs(self.world.dt - self.cfg.physics_dt_s) > 1e-12:
            raise ConfigError(
                f"physics_dt_s: the World steps {self.world.dt} s but the round configuration says "
                f"{self.cfg.physics_dt_s} s"
            )
        self.control_dt_s = self.cfg.control_dt_s
        self.recorder = recorder
        self.log_every = log_every or _Log()
        self.fsm = HandoverFSM(self.task, self.cfg)
        self.model = RobotModel("paper")
        path = Path(self.cfg.behaviour_file) if self.cfg.behaviour_file else None
        gains = load_gains(behavior, path) if path else load_gains(behavior)
        self.ic = ImpedanceController(self.model, gains, Actuation.from_preset(self.cfg.actuation))
        self.motion = PoseMotion(self.cfg.motion)
        self.hand_tracked = False
        self.hand_grab = 0.0
        self._ic_on = False
        self._target: str | None = None
        self._arrived = False
        self._last_ctrl: ControlOutput | None = None
        self._n = 0
        self._aborted: str | None = None
        self._transfer_err2: list[float] = []
        self._peak_force = 0.0
        self._n_events_logged = 0
        self._vel6 = np.zeros(6)
        self.blocked = False  # the approach waits for the hand to leave the robot's way
        self._site_p, self._site_R = self.world.grasp_site_view()
        self._bar_q, self._bar_v = self.world.bar_state_view()
        self.hand_pinch = 0.0
        self._logged_signal: str | None | bool = False  # False: not logged yet
        # read once: the config is frozen, and the tick should not recompute them
        self._placement_radius_m = self.cfg.placement_radius_m
        self._substeps = self.cfg.substeps
        self._palm_p = self.world.hand_position_view()
        self._handover_site: list[float] | None = None  # set by _check_path
        self._handover_goal: tuple[F64, F64] = (np.zeros(3), np.array([1.0, 0, 0, 0]))
        self._reset(hand_start)
        if self.recorder is not None:
            # the scene's geometry, once, and the light's first state (module app.sim.foxglove)
            self.recorder.log(foxglove.SCENE_TOPIC, 0.0, foxglove.scene_update(self.world.visuals))
            self._log_signal(0.0)

    # ---- scene set-up -------------------------------------------------------------------------------
    def _reset(self, hand_start: tuple[F64, F64] | None) -> None:
        w = self.world
        stage_round(w, self.task, self.cfg, hand_start)
        if self.task != "r2h":
            self.hand_grab = 1.0
        s = w.robot_state()
        p_site, _ = w.site_pose()
        self.site_in_base = mat_from_quat(s.q_world_base).T @ (p_site - s.p_world_base)
        self.motion.plan(s, s.p_world_base, s.q_world_base, 0.0)

    # ---- Activity protocol --------------------------------------------------------------------------
    @property
    def finished(self) -> bool:
        """True once the FSM reached DONE or FAILED."""
        return self.fsm.finished

    def abort(self, reason: str) -> None:
        """End the round now as a failure (experimenter or session error)."""
        if self.finished:
            return
        self._aborted = reason
        self.fsm.fail(self.world.t, f"aborted: {reason}")
        self._log_events()

    def view(self) -> WorldView:
        """What a participant sees now."""
        w, q_bar = self.world, self._bar_q
        qw, qx, qy, qz = q_bar[3:7].tolist()  # Python floats: cheaper than numpy scalars here
        axis = np.array([2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy)])
        return WorldView(
            w.t,
            w.signal,
            q_bar[0:3].copy(),
            axis,
            w.robot_holding,
            w.hand_holding,
            w.finger_angle,
            w.finger_speed,
        )

    def tick(self, hand: HandFrame | None) -> None:
        """Advance one control period with the latest hand input (None = keep the last one)."""
        if self.finished:
            return
        w = self.world
        if hand is not None:
            self._apply_hand(hand)
        obs = self._observe()
        cmds = self.fsm.step(obs)
        self._apply(cmds)
        if self.recorder is not None:
            self._log_events()
        s = w.robot_state_view()
        if self._ic_on:
            out = self.ic.compute(s)
            self._last_ctrl = out
            tau = out.tau
            if PHASE[self.fsm.state] == "transfer":
                ex, ey, ez = out.x_tilde[0:3].tolist()
                self._transfer_err2.append(ex * ex + ey * ey + ez * ez)
                fx, fy, fz = out.F[0:3].tolist()
                self._peak_force = max(self._peak_force, math.sqrt(fx * fx + fy * fy + fz * fz))
        else:
            if self._target == "handover" and not self._arrived:
                self._check_path(s)
            tau, self._arrived = self.motion.wrench(s, w.t)
            if self.blocked:
                self._arrived = False  # holding short of the target is not being there
            self._last_ctrl = None
        w.apply_control(tau)
        t_before, bad_before = w.t, w.instabilities
        w.step(self._substeps)
        if w.instabilities != bad_before:  # MuJoCo reset a diverged state: end the attempt, log nothing of it
            self.fsm.fail(t_before, "physics_unstable")
            self._log_events()
            return
        w.update_grasps(cmds.gripper == "close", self.hand_grab)
        self._n += 1
        if self.recorder is not None:
            self._log(tau)
            if self.fsm.finished:
                self._log_events()

    def status(self) -> dict[str, Any]:
        """JSON-able status for the participant view and the dashboard (never names the behaviour)."""
        w = self.world
        st = self.fsm.state
        _, _, n_hand, contact_f = w.bar_contacts()
        err = 0.0 if self._last_ctrl is None else float(np.linalg.norm(self._last_ctrl.x_tilde[0:3]))
        force = 0.0 if self._last_ctrl is None else float(np.linalg.norm(self._last_ctrl.F[0:3]))
        return {
            "phase": PHASE[st] if st not in (State.DONE, State.FAILED) else "done",
            "state": st.value,
            "cue": self._cue(),
            "t_s": w.t,
            "signal": w.signal,
            "contact_force_n": contact_f if n_hand else 0.0,
            "failed_attempts": self.fsm.failed_attempts,
            "gripper_error_m": err,
            "interaction_force_n": force,
            "reach": hand_reach(w),
        }

    def result(self) -> dict[str, Any] | None:
        """The outcome once finished: success, reason, failed attempts, timeline, objective numbers."""
        if not self.finished:
            return None
        f = self.fsm
        timeline = [{"t": 0.0, "state": State.IDLE.value, "phase": "approach"}]
        for e in f.events:
            timeline.append(
                {"t": e.t_s, "state": e.to_state, "phase": PHASE[State(e.to_state)], "reason": e.reason}
            )
        release_t = f.delivered_t if f.task != "h2r" else f.received_t
        return {
            "success": f.state is State.DONE,
            "reason": "delivered" if f.state is State.DONE else (f.failure_reason or "unknown"),
            "failed_attempts": f.failed_attempts,
            "duration_s": self.world.t,
            "task": self.task,
            "behavior": self.behavior,
            "timeline": timeline,
            "signal_t": f.signal_t,
            "release_t": release_t,
            "peak_force_n": self._peak_force,
            "gripper_error_rms_m": math.sqrt(float(np.mean(self._transfer_err2)))
            if self._transfer_err2
            else 0.0,
            "aborted": self._aborted,
        }

    # ---- internals ----------------------------------------------------------------------------------
    def _cue(self) -> str:
        """What the participant is asked to do now: a key of the study's ``[state]`` instructions."""
        st = self.fsm.state
        if st in (State.DONE, State.FAILED):
            return "end"
        if PHASE[st] == "retraction":
            return "retraction"
        if st is State.SIGNAL_FAILURE or st is State.REOPEN:
            return "failure"
        if st in (State.WAIT_HAND_RELEASE, State.HOLD):
            return "let_go"
        if st in (State.WAIT_FOR_PULL, State.RELEASE) or (st is State.SIGNAL and self.fsm.giving):
            return "offer"
        if st in (State.WAIT_FOR_OBJECT, State.CLOSE_GRIPPER, State.CHECK_GRASP, State.SIGNAL):
            return "receive"
        return "blocked" if self.blocked else "approach"

    def _check_path(self, s: RobotState) -> None:
        """Stop the approach short of a hand in the gripper's way, and resume once it has left."""
        w = self.world
        if self._handover_site is None:  # the goal is a fixed pose: where the grasp site will be, once
            goal_p, goal_q = self._target_pose("handover")
            self._handover_goal = (goal_p, goal_q)
            self._handover_site = (goal_p + mat_from_quat(goal_q) @ self.site_in_base).tolist()
        # the hand's distance to the segment from the grasp site to its goal, in scalar math (this
        # runs every tick of the approach; numpy on 3-vectors costs ten times more)
        hx, hy, hz = self._palm_p.tolist()
        ax, ay, az = self._site_p.tolist()
        bx, by, bz = self._handover_site
        abx, aby, abz = bx - ax, by - ay, bz - az
        u = ((hx - ax) * abx + (hy - ay) * aby + (hz - az) * abz) / max(
            abx * abx + aby * aby + abz * abz, 1e-12
        )
        u = min(max(u, 0.0), 1.0)
        dx, dy, dz = hx - (ax + u * abx), hy - (ay + u * aby), hz - (az + u * abz)
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        if not self.blocked and dist < BLOCK_M:
            self.blocked = True
            self.motion.plan(s, s.p_world_base.copy(), s.q_world_base.copy(), w.t)  # brake and hold here
        elif self.blocked and dist > UNBLOCK_M:
            self.blocked = False
            goal_p, goal_q = self._handover_goal
            self.motion.plan(s, goal_p, goal_q, w.t)

    def _apply_hand(self, hand: HandFrame) -> None:
        w = self.world
        self.hand_tracked = hand.tracked
        if not hand.tracked:
            return  # the hand holds its last target; the FSM sees it untracked
        w.set_hand_target(hand.p_world_palm, hand.q_world_palm)
        w.set_hand_fingers(hand.fingers)
        self.hand_grab = float(hand.grab)
        self.hand_pinch = float(hand.pinch)

    def _observe(self) -> Observation:
        w = self.world
        w.grasp_site_velocity_into(self._vel6)
        speed, push, radial, along, bar_speed = _kernels.observe(
            self._site_p, self._site_R, self._vel6, self._bar_q, self._bar_v
        )
        # positional, in Observation's field order (keywords cost a measurable share of the tick)
        return Observation(
            w.t,  # t_s
            self._arrived,  # arrived
            speed,  # gripper_speed_mps
            push,  # gripper_push_mps
            # aperture_m: the aperture costs a distance query, measured only where the FSM checks it
            w.gripper_aperture() if self.fsm.state is State.CHECK_GRASP else math.nan,
            abs(w.finger_speed) < 0.05,  # gripper_settled
            radial < self._placement_radius_m and abs(along) < 0.11,  # bar_in_gripper
            w.robot_holding,  # robot_holding
            w.hand_holding,  # hand_holding
            self.hand_tracked,  # hand_tracked
            bar_speed,  # bar_speed_mps
        )

    def _apply(self, c: Commands) -> None:
        w = self.world
        w.set_gripper(GRIPPER_CLOSED_RAD if c.gripper == "close" else GRIPPER_OPEN_RAD)
        if c.signal != w.signal:
            w.set_signal(c.signal)
        if c.ic and not self._ic_on:
            self.ic.x_d = None  # x_d = the pose at the switch-on, constant during the transfer
            self._ic_on = True
        elif not c.ic and self._ic_on:
            self._ic_on = False
            s = w.robot_state()
            self.motion.plan(s, s.p_world_base, s.q_world_base, w.t)
        if c.target != self._target:
            self._target = c.target
            self._arrived = False
            if c.target is not None:
                p, q = self._target_pose(c.target)
                self.motion.plan(w.robot_state(), p, q, w.t)

    def _target_pose(self, name: str) -> tuple[F64, F64]:
        """Base pose for a motion target (world)."""
        poses = self.cfg.poses
        if name in ("object_pre", "object"):
            bp, bq = self.world.bar_pose()
            axis = mat_from_quat(bq)[:, 2]
            grip = bp - HAND_GRIP_ON_BAR * axis  # the robot takes the bar's lower half
            q = quat_from_rpy([0.0, 0.0, math.radians(poses.object_yaw_deg)])
            R = mat_from_quat(q)
            back = poses.standoff_m if name == "object_pre" else 0.0
            return grip - R @ (self.site_in_base + np.array([back, 0.0, 0.0])), q
        return poses.base(name)

    def _log_events(self) -> None:
        rec = self.recorder
        if rec is None:
            return
        for e in self.fsm.events[self._n_events_logged :]:
            rec.log(
                "/fsm",
                e.t_s,
                msg.FsmEvent(t=e.t_s, from_state=e.from_state, to_state=e.to_state, reason=e.reason or ""),
            )
        self._n_events_logged = len(self.fsm.events)

    def _log_signal(self, t: float) -> None:
        """Log the signal light on ``/scene/signal`` when it changed since the last time (or never was)."""
        w = self.world
        if self.recorder is None or w.signal == self._logged_signal:
            return
        rgba = w.m.geom_rgba[w.signal_geom]
        state: foxglove.SignalState = (
            "ready" if w.signal == "ready" else ("failure" if w.signal == "failure" else "off")
        )
        self.recorder.log(foxglove.SIGNAL_TOPIC, t, foxglove.signal_update(w.visuals, state, rgba, t))
        self._logged_signal = w.signal

    def _log(self, tau: F64) -> None:
        rec, w, t = self.recorder, self.world, self.world.t
        assert rec is not None
        self._log_signal(t)
        if self._n % self.log_every.controller == 0:
            c = self._last_ctrl
            if c is not None:
                f_est = -c.F  # quasi-static estimate from the impedance model: f_ext ~ K_B xdot - K_D x_tilde
                rec.log(
                    "/controller",
                    t,
                    msg.Impedance(
                        x_tilde=c.x_tilde,  # type: ignore[arg-type]
                        xdot=c.xdot,  # type: ignore[arg-type]
                        u=tau[0:6],  # type: ignore[arg-type]
                        f_ext=f_est,  # type: ignore[arg-type]
                        saturated=bool(c.saturated),
                        ic_on=True,
                    ),
                )
        if self._n % self.log_every.state == 0:
            s = w.robot_state()
            R = mat_from_quat(s.q_world_base)
            rec.log(
                "/robot",
                t,
                msg.RobotSample(
                    p_world_base=s.p_world_base,  # type: ignore[arg-type]
                    q_world_base=s.q_world_base,  # type: ignore[arg-type]
                    v_world_base=s.v_world_base,  # type: ignore[arg-type]
                    w_world_base=R @ s.w_body_base,  # type: ignore[arg-type]
                    q_arm=s.q_arm,  # type: ignore[arg-type]
                    qd_arm=s.qd_arm,  # type: ignore[arg-type]
                    gripper_aperture=w.gripper_aperture(),
                ),
            )
            bp, bq = w.bar_pose()
            holder: Literal["both", "robot", "human", "none"] = (
                "both"
                if (w.robot_holding and w.hand_holding)
                else ("robot" if w.robot_holding else ("human" if w.hand_holding else "none"))
            )
            rec.log(
                "/object",
                t,
                msg.Bar(
                    p_world_bar=bp,  # type: ignore[arg-type]
                    q_world_bar=bq,  # type: ignore[arg-type]
                    v_world_bar=w.bar_velocity(),  # type: ignore[arg-type]
                    w_world_bar=w.bar_angular_velocity(),  # type: ignore[arg-type]
                    holder=holder,
                ),
            )
            hp, hq = w.hand_pose()
            rec.log(
                "/hand",
                t,
                msg.HandSample(
                    t=t,
                    tracked=self.hand_tracked,
                    p=hp,  # type: ignore[arg-type]
                    q=hq,  # type: ignore[arg-type]
                    fingers=w.hand_finger_targets(),  # type: ignore[arg-type]
                    grab=self.hand_grab,
                    pinch=self.hand_pinch,
                ),
            )
            # every moving body that is drawn (the frames of /scene's entities), world -> body
            v = w.visuals
            rec.log_frames(t, foxglove.WORLD_FRAME, v.frame_names, *w.body_poses(v.frame_bodies))


def run_headless(
    runner: RoundRunner,
    driver: HandDriver,
    on_frame: Callable[[HandFrame], None] | None = None,
    max_s: float | None = None,
) -> dict[str, Any]:
    """Run a round as fast as possible; returns the outcome. ``on_frame`` sees every hand input."""
    limit = max_s if max_s is not None else runner.cfg.round_timeout_s + 1.0
    while not runner.finished and runner.world.t < limit:
        fr = driver.frame(runner.view())
        if fr is not None and on_frame is not None:
            on_frame(fr)
        runner.tick(fr)
    if not runner.finished:
        runner.abort("time limit of the headless run")
    res = runner.result()
    assert res is not None
    return res
