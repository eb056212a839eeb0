"""The mouse-driven hand moves as a person's would: a drag that jumps the target past the floating bar
(as a slow page sends it) brings the palm in at <= 0.7 m/s, and the closing hand takes hold of the bar
instead of knocking it away. Real contact physics, the practice scene, the session's hand driver."""

from __future__ import annotations

import numpy as np
import pytest

import app.session._hands as hands
from app.hand.gizmo import GizmoSource
from app.handover.participant import PALM_AT_HANDOVER, Q_WORLD_PALM, WorldView
from app.session import PracticeActivity
from app.sim.world import World


def _drags(n: int) -> tuple[int, int, float]:
    """n jump-drags onto the bar: (times the bar was knocked > 3 cm before the close, times the close
    took hold, the palm's top speed in m/s)."""
    rng = np.random.default_rng(0)
    knocked = held = 0
    top = 0.0

    def tick(act: PracticeActivity, driver: hands.FeedDriver, w: World, k: int) -> float:
        """k control ticks; the palm's top speed over them (m/s)."""
        peak = 0.0
        for _ in range(k):
            act.tick(driver.frame(WorldView(w.t, None, np.zeros(3), np.array([0, 0, 1.0]), False, False)))
            peak = max(peak, float(np.linalg.norm(w.d.cvel[w.hand_body][3:])))
        return peak

    for _ in range(n):
        w = World()
        act = PracticeActivity(w, 100.0, 0.01, p_world_bar=np.zeros(3))
        target = np.asarray(PALM_AT_HANDOVER) + rng.uniform(-0.02, 0.02, 3) * (1, 1, 0.5) + (0, 0.01, 0)
        start = target + rng.uniform([-0.05, 0.15, -0.1], [0.15, 0.3, 0.1])
        mouse = GizmoSource(p_world_palm=start, q_world_palm=Q_WORLD_PALM)
        driver = hands.FeedDriver(mouse, "mouse")
        w.set_hand_pose(start, Q_WORLD_PALM)
        top = max(top, tick(act, driver, w, 30))
        past = target + (target - start) / np.linalg.norm(target - start) * 0.03
        mouse.push_pose(past, Q_WORLD_PALM)  # one page frame's jump, 3 cm past the bar
        top = max(top, tick(act, driver, w, 8))
        mouse.push_pose(target, Q_WORLD_PALM)  # and back onto it
        top = max(top, tick(act, driver, w, 50))
        knocked += float(np.linalg.norm(w.bar_pose()[0])) > 0.03
        mouse.push_grasp(1.0)
        top = max(top, tick(act, driver, w, 80))
        held += act.grasps >= 1
    return knocked, held, top


def test_a_jumping_drag_brings_the_hand_in_gently_and_it_takes_hold() -> None:
    knocked, held, top = _drags(6)
    assert knocked == 0 and held >= 5, (knocked, held)
    assert top < 0.75 * 1.2, top  # the palm follows the limited target (the weld adds little)


def test_without_the_limit_the_same_drags_knock_the_bar(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(hands, "GIZMO_MAX_SPEED_M_S", 1e9)
    monkeypatch.setattr(hands, "GIZMO_MAX_TURN_RAD_S", 1e9)
    knocked, held, top = _drags(6)
    assert knocked >= 2 and top > 2.0, (knocked, held, top)
