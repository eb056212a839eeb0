"""Scene batching from the MuJoCo model, snapshots, the practice activity, pacing, text guard: no server."""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from app.hand.frame import HandFrame, write_track
from app.hand.gizmo import GizmoSource
from app.hand.sources import open_source
from app.sim.world import World
from app.transforms import quat_from_axis_angle, quat_mul
from app.web import GeomTable, HandFeed, PracticeActivity, participant_text
from app.web._scene import _capsule, _unit_cylinder, quat_mul_rows, snapshot_of
from app.web._session import _Pacer, round_seed


@pytest.fixture(scope="module")
def world() -> World:
    return World()


@pytest.fixture(scope="module")
def table(world: World) -> GeomTable:
    return GeomTable.from_model(world.m)


def test_every_visual_geom_is_drawn_once_and_no_collision_geom(world: World, table: GeomTable) -> None:
    m = world.m
    drawn = np.concatenate([b.geoms for b in table.batches])
    assert len(drawn) == len(set(drawn.tolist()))
    expected = {g for g in range(m.ngeom) if m.geom_group[g] < 3 and m.geom_rgba[g, 3] > 0}
    assert set(drawn.tolist()) == expected
    assert not any(m.geom_group[g] >= 3 for g in drawn)
    assert table.skipped == []
    meshes = [g for g in drawn if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH]
    assert len(meshes) == 12  # the iCub hand's STL meshes
    # identical STLs share one batch: fewer nodes than meshes, and every hand batch is marked
    hand_batches = [b for b in table.batches if b.hand]
    assert 1 <= len(hand_batches) < 12
    assert sum(len(b.geoms) for b in hand_batches) == 12
    # the enclosure and the rails never move: sent once, not in the snapshots
    static = {int(g) for b in table.batches if b.rows is None for g in b.geoms}
    assert {m.geom("wall_deck").id, m.geom("rail_port_low").id} <= static
    assert m.geom("bar_visual").id in set(table.dyn_geoms.tolist())
    assert m.geom("signal_light").id in set(table.dyn_geoms.tolist())


def test_snapshot_poses_match_mujoco_geom_frames(world: World, table: GeomTable) -> None:
    world.set_bar_pose(np.array([0.1, -0.2, 0.3]), quat_from_axis_angle([1, 1, 0], 0.7))
    snap = snapshot_of(table, world.m, world.d, seq=1, hand_tracked=True)
    for row, g in enumerate(table.dyn_geoms):
        np.testing.assert_allclose(snap.p_world_geom[row], world.d.geom_xpos[g], atol=1e-12)
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, snap.q_world_geom[row])
        np.testing.assert_allclose(R, world.d.geom_xmat[g], atol=1e-9)


def test_signal_colour_reaches_the_snapshot(world: World, table: GeomTable) -> None:
    col = int(np.flatnonzero(table.visual_geoms == world.signal_geom)[0])
    world.set_signal("ready")
    on = snapshot_of(table, world.m, world.d, 2, True).rgba[col]
    world.set_signal(None)
    off = snapshot_of(table, world.m, world.d, 3, True).rgba[col]
    assert on[1] > 0.9 and on[0] < 0.2  # green
    assert np.all(off[:3] < 0.3)


def test_quat_mul_rows_matches_transforms() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(size=(20, 4))
    b = rng.normal(size=(20, 4))
    out = quat_mul_rows(a, b)
    for i in range(20):
        np.testing.assert_allclose(out[i], quat_mul(a[i], b[i]), atol=1e-12)


def test_primitive_meshes_have_mujoco_extents() -> None:
    v, f = _unit_cylinder()
    np.testing.assert_allclose(v.min(axis=0), [-1, -1, -1], atol=1e-9)
    np.testing.assert_allclose(v.max(axis=0), [1, 1, 1], atol=1e-9)
    assert f.max() < len(v)
    v, _ = _capsule(0.012, 0.044)
    np.testing.assert_allclose(v.max(axis=0), [0.012, 0.012, 0.044 + 0.012], atol=1e-6)


def test_participant_text_removes_behaviour_names() -> None:
    assert participant_text("Hold the bar") == "Hold the bar"
    out = participant_text("The RIGID controller, not the compliant one")
    assert "rigid" not in out.lower() and "compliant" not in out.lower()


def _gizmo_frame(p: tuple[float, float, float]) -> HandFrame:
    g = GizmoSource()
    g.open()
    f = g.push_pose(np.array(p), g.current().q_world_palm)
    g.close()
    return f


def test_practice_hand_follows_robot_holds_and_timer_ends() -> None:
    w = World()
    act = PracticeActivity(w, practice_s=0.6, control_dt_s=0.004, p_world_bar=np.array([0.0, 0.0, 0.0]))
    p_base0 = w.robot_state().qpos[0:3].copy()
    target = np.array([0.08, 0.05, 0.12])
    frame = _gizmo_frame((0.08, 0.05, 0.12))
    w.apply_grasp_force(np.array([0.5, 0.0, 0.0]))  # a push on the gripper: the hold must resist it
    n = 0
    while not act.finished:
        act.tick(frame)
        n += 1
    assert n == 150
    assert act.t_s == pytest.approx(0.6)
    p_palm, _ = w.hand_pose()
    assert np.linalg.norm(p_palm - target) < 0.01
    drift = np.linalg.norm(w.robot_state().qpos[0:3] - p_base0)
    assert drift < 0.02  # 0.5 N against a 20 N/m hold: <= 2.5 cm at rest, less while it builds up
    st = act.status()
    assert st["phase"] == "practice" and st["remaining_s"] == 0.0
    assert act.result() == {"success": True, "reason": None, "failed_attempts": 0, "duration_s": act.t_s}
    assert not w.warnings()


def test_practice_abort_and_untracked_hand_holds_target() -> None:
    w = World()
    act = PracticeActivity(w, practice_s=math.inf)
    p0, _ = w.hand_pose()
    act.tick(None)
    lost = HandFrame(0.0, False, "right", np.array([0.3, 0.3, 0.3]), np.array([1.0, 0, 0, 0]), np.zeros(11))
    for _ in range(20):
        act.tick(lost)
    assert np.linalg.norm(w.hand_pose()[0] - p0) < 1e-3  # an untracked frame does not move the hand
    assert not act.finished and act.result() is None
    act.abort("skipped")
    assert act.finished and act.result()["reason"] == "skipped"  # type: ignore[index]


def test_pacer_catches_up_then_drops_a_long_stall() -> None:
    t = [0.0]
    slept: list[float] = []

    def clock() -> float:
        return t[0]

    def sleep(dt: float) -> None:
        slept.append(dt)
        t[0] += dt

    p = _Pacer(0.004, 0.05, clock, sleep)
    assert p.wait() == 0.0  # first tick due now
    assert p.wait() == 0.0 and slept[-1] == pytest.approx(0.004)
    t[0] += 0.010  # the tick took 10 ms: the next two start late, without sleeping
    assert p.wait() == pytest.approx(0.006)
    assert p.wait() == pytest.approx(0.002)
    assert p.wait() == 0.0
    t[0] += 0.5  # a stall longer than max_lag: the backlog is dropped, not replayed
    assert p.wait() == pytest.approx(0.496)
    assert p.dropped_s == pytest.approx(0.496)
    assert p.wait() == 0.0


def test_round_seed_is_stable_and_distinct() -> None:
    assert round_seed(5, 0, 1) == round_seed(5, 0, 1)
    assert len({round_seed(5, k, a) for k in range(4) for a in (1, 2)}) == 8


def test_hand_feed_replays_a_track_in_a_loop(tmp_path: Path) -> None:
    frames = [
        HandFrame(t, True, "right", np.array([t, 0.0, 0.0]), np.array([1.0, 0, 0, 0]), np.zeros(11))
        for t in (0.0, 0.5, 1.0)
    ]
    path = tmp_path / "t.jsonl"
    write_track(path, frames)
    feed = HandFeed(open_source(path), "t")
    assert not feed.live
    got = [feed.frame(t) for t in (0.0, 0.6, 0.99, 1.2, 1.6)]
    assert [f.p_world_palm[0] for f in got if f is not None] == [0.0, 0.5, 0.5, 0.0, 0.5]
    feed.close()
