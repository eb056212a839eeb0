"""Controlled stepping against bare ``mj_step`` of the same scene, control at physics rate (1 kHz).

Two states of the full scene (robot, bar, iCub hand): the robot floating free (no contact), and the
transfer phase (the bar closed in the gripper: contacts on both pads), which is when the impedance
controller runs. Bare and controlled loops alternate, best of five, in one process.
"""

from __future__ import annotations

import mujoco
import numpy as np

from app.control.gains import load_gains
from app.control.impedance import ImpedanceController
from app.control.model import RobotModel
from app.sim.scene import SceneConfig
from app.sim.world import World
from bench.common import Row, best_of

N_STEPS = 4000


def _world(transfer: bool) -> World:
    w = World(SceneConfig())
    w.set_robot_pose(np.array([-0.45, 0.0, 0.0]), np.array([1.0, 0, 0, 0]), np.zeros(2))
    if transfer:
        p, _ = w.site_pose()
        w.set_bar_pose(p, np.array([1.0, 0, 0, 0]))
        w.set_gripper(1.25)
        w.step(800)
    return w


def _measure(label: str, transfer: bool) -> list[Row]:
    w = _world(transfer)
    m, d = w.m, w.d
    ctrl = ImpedanceController(RobotModel("paper"), load_gains("rigid"))
    step = ctrl.bind(d.qpos[0:9], d.qvel[0:8], d.ctrl)
    state = mujoco.MjData(m)
    mujoco.mj_copyData(state, m, d)

    def bare() -> None:
        mujoco.mj_copyData(d, m, state)
        for _ in range(N_STEPS):
            mujoco.mj_step(m, d)

    def controlled() -> None:
        mujoco.mj_copyData(d, m, state)
        for _ in range(N_STEPS):
            step()
            mujoco.mj_step(m, d)

    controlled()  # compile and warm up
    t_bare, t_ctl = [], []
    for _ in range(3):
        t_bare.append(best_of(bare, 2))
        t_ctl.append(best_of(controlled, 2))
    tb, tc = min(t_bare), min(t_ctl)
    sim_s = N_STEPS * m.opt.timestep
    return [
        Row("control", f"{label}: bare mj_step", tb / N_STEPS * 1e6, "us/step"),
        Row(
            "control",
            f"{label}: physics + Pinocchio + law",
            tc / N_STEPS * 1e6,
            "us/step",
            tc / tb,
            "bare mj_step",
            "<= 1.5x",
        ),
        Row("control", f"{label}: real-time factor (1 kHz)", sim_s / tc, "x real time"),
    ]


def run() -> list[Row]:
    """Both states, free-floating first."""
    return _measure("free-floating", False) + _measure("transfer (bar in gripper)", True)
