"""Grasps on the committed tracks with the geometry made for contact (fitted primitives, explicit pairs).

The six committed tracks (``data/tracks``) were recorded with the iCub's convex mesh links; replayed
now, against capsules and boxes fitted to those meshes, every round must end as it did then, and
every grasp must engage on real contacts and hold the bar until its holder opens.
"""

from __future__ import annotations

import numpy as np
import pytest

from app.hand.frame import read_track
from app.handover.participant import bar_in_reach
from app.handover.runner import RoundRunner, TrackDriver, run_headless
from app.handover.tracks import COMMITTED, TRACKS_DIR
from app.sim.world import World
from app.transforms import mat_from_quat

# (success, reason, failed attempts) of each track and behaviour, as recorded with the mesh-based
# hand before the collision geometry changed (issue 18): they must not change
OUTCOMES = {
    ("r2h-take", "rigid"): (True, "delivered", 0),
    ("r2h-take", "compliant"): (True, "delivered", 0),
    ("r2h-never-take", "rigid"): (False, "timeout", 1),
    ("r2h-never-take", "compliant"): (False, "timeout", 1),
    ("r2h-let-go", "rigid"): (False, "object_lost", 1),
    ("r2h-let-go", "compliant"): (False, "object_lost", 1),
    ("h2r-give", "rigid"): (True, "delivered", 0),
    ("h2r-give", "compliant"): (True, "delivered", 0),
    ("h2r-outside-first", "rigid"): (True, "delivered", 1),
    ("h2r-outside-first", "compliant"): (True, "delivered", 1),
    ("collab", "rigid"): (True, "delivered", 0),
    ("collab", "compliant"): (True, "delivered", 0),
}


class GraspLog:
    """Watches a World's grasp assist tick by tick: engagements with the contacts that made them, and
    the largest drift of the bar relative to its holder while a weld holds it."""

    def __init__(self, world: World) -> None:
        self.w = world
        self.events: list[tuple[float, str, str, tuple[bool, bool, int]]] = []  # t, who, on/off, contacts
        self.max_drift_m = {"robot": 0.0, "hand": 0.0}
        self._ref: dict[str, np.ndarray] = {}
        self._held = {"robot": world.robot_holding, "hand": world.hand_holding}
        for who in ("robot", "hand"):
            if self._held[who]:
                self._ref[who] = self._bar_in(who)
        update = world.update_grasps

        def spy(closing: bool, grab: float) -> None:
            update(closing, grab)
            self._after()

        world.update_grasps = spy  # type: ignore[method-assign]

    def _holder_pose(self, who: str) -> tuple[np.ndarray, np.ndarray]:
        w = self.w
        if who == "hand":
            p, q = w.hand_pose()
            return p, mat_from_quat(q)
        return w.site_pose()

    def _bar_in(self, who: str) -> np.ndarray:
        """The bar's centre in the holder's frame (m)."""
        p, R = self._holder_pose(who)
        return R.T @ (self.w.bar_pose()[0] - p)

    def _after(self) -> None:
        w = self.w
        now = {"robot": w.robot_holding, "hand": w.hand_holding}
        for who in ("robot", "hand"):
            if now[who] != self._held[who]:
                left, right, n_hand, _ = w.bar_contacts(with_force=False)
                reach = bar_in_reach(*w.hand_pose(), *w.bar_pose())
                self.events.append((w.t, who, "on" if now[who] else "off", (left, right, n_hand, reach)))
                if now[who]:
                    self._ref[who] = self._bar_in(who)
            elif now[who]:
                drift = float(np.linalg.norm(self._bar_in(who) - self._ref[who]))
                self.max_drift_m[who] = max(self.max_drift_m[who], drift)
        self._held = now


def replay(track: str, behavior: str) -> tuple[dict, RoundRunner, GraspLog]:
    frames = read_track(TRACKS_DIR / f"{track}.jsonl")
    task = COMMITTED[track][0]
    runner = RoundRunner(task, behavior, hand_start=(frames[0].p_world_palm, frames[0].q_world_palm))
    log = GraspLog(runner.world)
    out = run_headless(runner, TrackDriver(frames))
    assert runner.world.warnings() == {}
    return out, runner, log


@pytest.mark.parametrize(("track", "behavior"), sorted(OUTCOMES))
def test_every_committed_track_ends_as_it_did_with_the_mesh_hand(track: str, behavior: str) -> None:
    out, _, log = replay(track, behavior)
    assert (out["success"], out["reason"], out["failed_attempts"]) == OUTCOMES[(track, behavior)]
    # every weld engaged on real contacts: both pads for the robot; for the hand two or more links, or
    # one with the bar across the palm's grasp box
    for _, who, change, (left, right, n_hand, reach) in log.events:
        if change == "on" and who == "robot":
            assert left and right
        if change == "on" and who == "hand":
            assert n_hand >= 2 or (n_hand == 1 and reach), (n_hand, reach)
    # and held: the bar stays where it was in the holder's grip while the weld is on
    assert log.max_drift_m["robot"] < 0.005
    assert log.max_drift_m["hand"] < 0.005


def test_robot_to_human_the_gripper_grasps_then_the_hand_takes_the_bar() -> None:
    out, runner, log = replay("r2h-take", "rigid")
    changes = [(who, change) for _, who, change, _ in log.events]
    assert changes == [("robot", "on"), ("hand", "on"), ("robot", "off")]
    w = runner.world
    assert w.hand_holding and not w.robot_holding
    # the hand's links still touch the bar at the end: it is held by contact, not only by the weld
    _, _, n_hand, force = w.bar_contacts()
    assert n_hand >= 2 and force > 0.0


def test_human_to_robot_the_gripper_closes_on_the_bar_and_keeps_it() -> None:
    out, runner, log = replay("h2r-give", "compliant")
    changes = [(who, change) for _, who, change, _ in log.events]
    assert changes == [("robot", "on"), ("hand", "off")]
    w = runner.world
    left, right, _, force = w.bar_contacts()
    assert w.robot_holding and left and right and force > 0.0
    # the pads stopped on the bar (0.030 m thick; a bar held off the pads' centre opens them a little)
    assert 0.027 < w.gripper_aperture() < 0.040


@pytest.mark.parametrize(("track", "behavior"), [("h2r-give", "rigid"), ("collab", "compliant")])
def test_while_the_gripper_holds_its_pads_stay_on_the_bar(track: str, behavior: str) -> None:
    """The weld removes slip but the contacts stay real: from the grasp to the end of the round (the
    hand has let go) both pads keep touching the bar, so the fingers rest on it (near 0.56 rad, where
    the pads close on a 0.03 m bar) instead of closing through it (1.25 rad)."""
    frames = read_track(TRACKS_DIR / f"{track}.jsonl")
    runner = RoundRunner(
        COMMITTED[track][0], behavior, hand_start=(frames[0].p_world_palm, frames[0].q_world_palm)
    )
    w = runner.world
    held_ticks, both_pads, finger_max = 0, 0, 0.0
    step = w.step

    def watch(n: int = 1) -> None:
        nonlocal held_ticks, both_pads, finger_max
        step(n)
        if w.robot_holding:
            left, right, _, _ = w.bar_contacts(with_force=False)
            held_ticks += 1
            both_pads += left and right
            finger_max = max(finger_max, w.finger_angle)

    w.step = watch  # type: ignore[method-assign]
    out = run_headless(runner, TrackDriver(frames))
    assert out["success"]
    assert held_ticks > 100
    assert both_pads >= 0.95 * held_ticks
    assert finger_max < 0.7
