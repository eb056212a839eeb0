"""Gizmo sources: scripted keyframes reach their targets; live pushes are thread-safe."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from app.hand import ICUB_LOWER, ICUB_UPPER, GizmoKeyframe, GizmoSource, ScriptedGizmoSource
from app.hand.retarget import POWER_POSTURE
from app.transforms import quat_from_axis_angle, quat_mul

Q0 = (1.0, 0.0, 0.0, 0.0)


def test_scripted_sequence_reaches_each_target() -> None:
    q1 = tuple(quat_from_axis_angle([0, 0, 1], np.pi / 2))
    q2 = tuple(quat_mul(quat_from_axis_angle([1, 0, 0], 0.7), q1))
    keys = [
        GizmoKeyframe(0.0, (0.2, 0.0, 0.0), Q0, 0.0),
        GizmoKeyframe(1.0, (0.1, 0.05, 0.02), q1, 0.5),  # type: ignore[arg-type]
        GizmoKeyframe(1.5, (0.05, 0.0, 0.0), q2, 1.0),  # type: ignore[arg-type]
    ]
    src = ScriptedGizmoSource(keys, rate_hz=50.0)
    frames = list(src)
    t = np.array([f.t_s for f in frames])
    assert t[0] == 0.0 and t[-1] == pytest.approx(1.5) and np.all(np.diff(t) > 0)
    assert len(frames) == 76
    for k in keys:
        f = next(f for f in frames if abs(f.t_s - k.t_s) < 1e-9)
        np.testing.assert_allclose(f.p_world_palm, k.p_world_palm, atol=1e-12)
        assert abs(float(np.dot(f.q_world_palm, k.q_world_palm))) == pytest.approx(1.0, abs=1e-12)
        assert f.grab == pytest.approx(k.grasp)
        assert f.tracked
    last = frames[-1]
    np.testing.assert_allclose(last.fingers, POWER_POSTURE, atol=1e-12)  # grasp 1: the power posture
    np.testing.assert_allclose(frames[0].fingers, 0.0)
    for f in frames:
        assert np.all(f.fingers >= ICUB_LOWER) and np.all(f.fingers <= ICUB_UPPER)
        assert np.linalg.norm(f.q_world_palm) == pytest.approx(1.0)
    mid = src.at(0.5)  # halfway between the first two: linear position, slerp orientation
    np.testing.assert_allclose(mid.p_world_palm, [0.15, 0.025, 0.01], atol=1e-12)
    np.testing.assert_allclose(mid.q_world_palm, quat_from_axis_angle([0, 0, 1], np.pi / 4), atol=1e-12)
    assert src.at(99.0).p_world_palm.tolist() == [0.05, 0.0, 0.0]  # held after the last keyframe


def test_scripted_sequence_validates() -> None:
    with pytest.raises(ValueError, match="increasing"):
        ScriptedGizmoSource([GizmoKeyframe(1.0, (0, 0, 0), Q0), GizmoKeyframe(1.0, (0, 0, 0), Q0)])
    with pytest.raises(ValueError, match="zero norm"):
        ScriptedGizmoSource([GizmoKeyframe(0.0, (0, 0, 0), (0, 0, 0, 0))])
    with pytest.raises(ValueError, match="position"):
        ScriptedGizmoSource([GizmoKeyframe(0.0, (0, float("nan"), 0), Q0)])


def test_live_gizmo_latest_is_the_pushed_target() -> None:
    now = [10.0]
    src = GizmoSource(clock=lambda: now[0])
    with src:
        first = src.latest()
        assert first is not None and first.tracked and first.t_s == 0.0
        now[0] = 10.5
        q = quat_from_axis_angle([0, 1, 0], 0.3)
        src.push_pose([0.1, -0.02, 0.03], q)
        now[0] = 10.75
        src.push_grasp(0.5)
        f = src.latest()
        assert f is not None
        assert f.t_s == pytest.approx(0.75)
        np.testing.assert_allclose(f.p_world_palm, [0.1, -0.02, 0.03])
        np.testing.assert_allclose(f.q_world_palm, q)
        np.testing.assert_allclose(f.fingers, 0.5 * np.asarray(POWER_POSTURE))
        assert [g.t_s for g in src.poll()] == [0.0, 0.5, 0.75]
        with pytest.raises(ValueError):
            src.push_grasp(float("nan"))
        with pytest.raises(ValueError):
            src.push_pose([0.0, 0.0], q)
        assert src.push(grasp=2.0).grab == 1.0  # clipped


def test_live_gizmo_threads_push_while_the_loop_pulls() -> None:
    src = GizmoSource()
    src.open()
    stop = threading.Event()

    def ui(k: int) -> None:
        for i in range(300):
            src.push(p_world_palm=[0.1 * k, 0.001 * i, 0.0], grasp=i / 300)

    threads = [threading.Thread(target=ui, args=(k,)) for k in range(3)]
    for t in threads:
        t.start()
    seen = 0
    while any(t.is_alive() for t in threads):
        f = src.latest()
        assert f is not None and np.all(np.isfinite(f.p_world_palm))
        seen += len(src.poll())
    for t in threads:
        t.join()
    stop.set()
    seen += len(src.poll())
    src.close()
    assert seen == 901  # the opening frame and every push, none lost
    assert list(src) == []  # closed and drained: iteration ends
