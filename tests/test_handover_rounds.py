"""Handover rounds through real contact physics in MuJoCo, replayed headless from the committed tracks."""

from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from app.hand.frame import read_track
from app.handover.fsm import State
from app.handover.runner import RoundRunner, TrackDriver, run_headless
from app.handover.tracks import TRACKS_DIR

ENTERED: set[str] = set()


def replay(track: str, task: str, behavior: str, recorder=None) -> tuple[dict, RoundRunner]:
    frames = read_track(TRACKS_DIR / f"{track}.jsonl")
    first = frames[0]
    runner = RoundRunner(
        task, behavior, recorder=recorder, hand_start=(first.p_world_palm, first.q_world_palm)
    )
    out = run_headless(runner, TrackDriver(frames))
    ENTERED.update(e["state"] for e in out["timeline"])
    assert runner.world.warnings() == {}
    return out, runner


@pytest.mark.parametrize("behavior", ["rigid", "compliant"])
@pytest.mark.parametrize(("track", "task"), [("r2h-take", "r2h"), ("h2r-give", "h2r"), ("collab", "collab")])
def test_every_task_succeeds_with_both_behaviours(track: str, task: str, behavior: str) -> None:
    out, runner = replay(track, task, behavior)
    assert out["success"], out["reason"]
    assert out["failed_attempts"] == 0
    states = [e["state"] for e in out["timeline"]]
    assert states[-1] == "done"
    w = runner.world
    if task == "h2r":
        assert w.robot_holding and not w.hand_holding  # the robot has the bar
    else:
        assert w.hand_holding and not w.robot_holding  # the person has the bar
        assert "release" in states and "wait_for_pull" in states
    # the phases come in the paper's order
    phases = [e["phase"] for e in out["timeline"]]
    first = {p: phases.index(p) for p in ("approach", "transfer", "retraction")}
    assert first["approach"] < first["transfer"] < first["retraction"]
    assert out["signal_t"] is not None and out["release_t"] > out["signal_t"]


def test_rigid_yields_less_than_compliant_during_the_pull() -> None:
    rigid, _ = replay("r2h-take", "r2h", "rigid")
    compliant, _ = replay("r2h-take", "r2h", "compliant")
    # same pull: the rigid gripper pushes back harder; the compliant one strays further
    assert rigid["peak_force_n"] > compliant["peak_force_n"]


def test_a_hand_that_never_takes_the_bar_times_out_with_the_bar_held() -> None:
    out, runner = replay("r2h-never-take", "r2h", "rigid")
    assert not out["success"] and out["reason"] == "timeout"
    assert out["failed_attempts"] == 1
    assert runner.world.robot_holding and not runner.world.hand_holding
    assert [e["state"] for e in out["timeline"]][-2:] == ["wait_for_pull", "failed"]


def test_a_hand_that_lets_go_leaves_the_bar_floating() -> None:
    out, runner = replay("r2h-let-go", "r2h", "compliant")
    assert not out["success"] and out["reason"] == "object_lost"
    w = runner.world
    assert not w.robot_holding and not w.hand_holding
    assert np.linalg.norm(w.bar_velocity()) > 0.02  # drifting away in zero g
    assert out["failed_attempts"] == 1


@pytest.mark.parametrize("behavior", ["rigid", "compliant"])
def test_placement_outside_the_gripper_fails_then_succeeds(behavior: str) -> None:
    out, _ = replay("h2r-outside-first", "h2r", behavior)
    states = [e["state"] for e in out["timeline"]]
    assert out["success"]
    assert out["failed_attempts"] >= 1
    i = states.index("reopen")
    assert states[i - 2 : i + 3] == [
        "close_gripper",
        "check_grasp",
        "reopen",
        "signal_failure",
        "wait_for_object",
    ]
    assert states.count("check_grasp") == out["failed_attempts"] + 1  # the last try succeeds
    reasons = [e.get("reason", "") for e in out["timeline"]]
    assert any("<= beta" in r for r in reasons)


def test_every_state_is_entered() -> None:
    # runs after the tests above in this module (pytest keeps file order)
    missing = {s.value for s in State} - ENTERED
    assert missing == set()


def test_two_replays_give_identical_logs(tmp_path: Path, capsys) -> None:
    outs = []
    for k in range(2):
        log = tmp_path / f"run{k}.mcap"
        rc = main(
            ["replay", "--task", "h2r", "--behavior", "compliant", "--hand", "h2r-give", "--log", str(log)]
        )
        assert rc == 0
        outs.append(capsys.readouterr().out.replace(str(log), "LOG"))
    assert outs[0] == outs[1]
    a, b = (tmp_path / "run0.mcap").read_bytes(), (tmp_path / "run1.mcap").read_bytes()
    assert len(a) > 10_000 and a == b
    assert "outcome: success (delivered)" in outs[0]
    assert "phase timings" in outs[0]


def test_replay_logs_the_controller_numbers(tmp_path: Path) -> None:
    from study.recorder import RoundRecorder, read_round

    log = tmp_path / "r.mcap"
    rec = RoundRecorder(
        log, {"participant": "t", "round_index": 0, "task": "r2h", "behaviour": "rigid", "seed": 0}
    )
    seen = []
    runner_out, runner = None, None
    frames = read_track(TRACKS_DIR / "r2h-take.jsonl")
    runner = RoundRunner(
        "r2h", "rigid", recorder=rec, hand_start=(frames[0].p_world_palm, frames[0].q_world_palm)
    )
    orig = runner.ic.compute

    def spy(s):
        out = orig(s)
        seen.append(out.x_tilde.copy())
        return out

    runner.ic.compute = spy  # type: ignore[method-assign]
    runner_out = run_headless(runner, TrackDriver(frames))
    rec.close()
    data = read_round(log)
    ctl = [p for _, p in data["/controller"]]
    assert len(ctl) == len(seen) > 100
    assert np.allclose(np.array([c["x_tilde"] for c in ctl]), np.array(seen))
    fsm = [p["to_state"] for _, p in data["/fsm"]]
    assert fsm == [e["state"] for e in runner_out["timeline"][1:]]
    assert len(data["/tf"]) == len(data["/robot"]) > 100


def test_bad_inputs(tmp_path: Path, capsys) -> None:
    with pytest.raises(ValueError, match="task: unknown 'r2r'; choose one of r2h, h2r, collab"):
        RoundRunner("r2r", "rigid")
    with pytest.raises(ValueError, match="behavior: unknown 'soft'; choose one of rigid, compliant"):
        RoundRunner("r2h", "soft")
    with pytest.raises(TrackDriver.__init__.__class__ if False else ValueError, match="no frames"):
        TrackDriver([])
    lines = (TRACKS_DIR / "r2h-take.jsonl").read_text().splitlines()
    bad = tmp_path / "nonmono.jsonl"
    bad.write_text("\n".join([lines[0], lines[1], lines[3], lines[2]]) + "\n")
    assert main(["replay", "--task", "r2h", "--behavior", "rigid", "--hand", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "does not increase" in err and "frame 2" in err
    nan = tmp_path / "nan.jsonl"
    nan.write_text("\n".join([lines[0], lines[1].replace('"grab":', '"grab":NaN,"x":')]) + "\n")
    assert main(["replay", "--task", "r2h", "--behavior", "rigid", "--hand", str(nan)]) == 2
    assert "frame 0" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["replay", "--task", "x", "--behavior", "rigid", "--hand", "r2h-take"])
    assert "invalid choice: 'x' (choose from 'r2h', 'h2r', 'collab')" in capsys.readouterr().err
