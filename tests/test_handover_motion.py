"""Approach/retraction motion: speed limits hold, the target is reached, compiled == reference."""

import numpy as np

from app.control.model import RobotState
from app.handover.config import MotionLimits
from app.handover.motion import PoseMotion
from app.sim.world import World
from app.transforms import quat_from_rpy


def test_compiled_wrench_equals_the_reference() -> None:
    rng = np.random.default_rng(0)
    pm = PoseMotion(MotionLimits())
    for _ in range(20):
        q = rng.normal(size=4)
        s = RobotState(
            np.concatenate([rng.normal(size=3), q / np.linalg.norm(q), [0, 0]]), rng.normal(size=8)
        )
        pm.plan(s, rng.normal(size=3), quat_from_rpy(rng.uniform(-1, 1, 3)), 0.0)
        t = rng.uniform(0, pm.T)
        a, arr_a = pm.wrench(s, t)
        b, arr_b = pm.wrench_reference(s, t)
        assert np.allclose(a, b, atol=1e-9) and arr_a == arr_b


def test_move_respects_the_speed_limit_and_arrives() -> None:
    lim = MotionLimits()
    w = World()
    w.set_robot_pose(np.array([-1.2, 0.0, 0.0]), np.array([1.0, 0, 0, 0]), np.zeros(2))
    pm = PoseMotion(lim)
    target_p, target_q = np.array([-0.6, 0.3, 0.1]), quat_from_rpy([0, 0, 0.6])
    pm.plan(w.robot_state(), target_p, target_q, 0.0)
    vmax, arrived = 0.0, False
    while w.t < pm.T + 5.0 and not arrived:
        tau, arrived = pm.wrench(w.robot_state_view(), w.t)
        w.apply_control(tau)
        w.step(10)
        vmax = max(vmax, float(np.linalg.norm(w.robot_state().v_world_base)))
    assert arrived
    assert np.linalg.norm(w.robot_state().p_world_base - target_p) < lim.arrive_pos_m
    assert vmax <= lim.v_max * 1.05  # the PD follows the smooth-step profile within 5 %
