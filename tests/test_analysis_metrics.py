"""Objective metrics of one round: a hand-built h2r round with known answers, MCAP reading, fallbacks."""

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import NonSeekingReader

from study.analysis.metrics import MetricSettings, hand_activity, round_metrics, timeline_from_log
from study.analysis.roundlog import McapScan, read_round_log
from study.recorder import RoundRecorder

META = {"participant": "P01", "round_index": 0, "task": "h2r", "behaviour": "rigid", "seed": 1}
# (t, state entered) of a human-to-robot round; "idle" holds from 0 to 0.5 s.
STATES = [
    (0.5, "open_gripper"),
    (1.0, "move_to_handover"),
    (5.0, "ic_on"),
    (5.0, "signal"),
    (5.0, "wait_for_object"),
    (7.0, "close_gripper"),
    (7.5, "check_grasp"),
    (7.5, "wait_hand_release"),
    (8.5, "ic_off"),
    (8.5, "retract"),
    (10.0, "done"),
]
RATE = 100.0
REACH = (5.5, 6.9)  # the palm moves at 0.2 m/s toward the robot
WITHDRAW = (8.0, 9.0)  # and back


def palm(t: float) -> list[float]:
    x = 0.4 - 0.2 * np.clip(t - REACH[0], 0, REACH[1] - REACH[0]) + 0.2 * np.clip(t - WITHDRAW[0], 0, 1.0)
    return [float(x), 0.1, 0.0]


def force(t: float) -> float:
    return 4.0 * np.sin(np.pi * (t - 7.0) / 1.0) ** 2 if 7.0 <= t < 8.0 else 0.2


def controller(x: float, f: float) -> dict[str, Any]:
    zeros = [0.0] * 6
    return {"x_tilde": [x, 0, 0, 0, 0, 0], "xdot": zeros, "u": zeros, "f_ext": [0, -f, 0, 0, 0, 0],
            "saturated": False, "ic_on": True}  # fmt: skip


def write_round(path: Path) -> None:
    """Record the round with the project's recorder."""
    previous = ["idle"] + [s for _, s in STATES[:-1]]
    events = [
        (t, 0, "/fsm", {"t": t, "from_state": prev, "to_state": s, "reason": "test"})
        for (t, s), prev in zip(STATES, previous, strict=True)
    ]
    for i in range(int(10.0 * RATE) + 1):
        t = i / RATE
        holder = "human" if t < 7.5 else ("both" if t < 8.0 else "robot")
        hand = {"t": t, "tracked": True, "p": palm(t), "q": [1, 0, 0, 0], "fingers": [0.0] * 11}
        events.append((t, 2, "/hand", hand))
        events.append(
            (t, 3, "/object", {"p_world_bar": [0, 0, 0], "q_world_bar": [1, 0, 0, 0], "holder": holder})
        )
        if 5.0 <= t < 8.5:
            events.append((t, 1, "/controller", controller(0.001 + 0.004 * (force(t) > 1.0), force(t))))
    events.append((4.0, 1, "/controller", controller(0.5, 50.0)))  # not in the transfer: excluded
    events.sort(key=lambda e: (e[0], e[1]))
    with RoundRecorder(path, META) as rec:
        for t, _, channel, payload in events:
            rec.log(channel, t, payload)


def collect(messages: Iterator[tuple[str, int, Any]]) -> list[tuple[str, int, bytes]]:
    """Every message an iterator yields before it ends or fails."""
    out = []
    try:
        for topic, t, payload in messages:
            out.append((topic, t, bytes(payload)))
    except Exception:
        pass
    return out


def test_hand_built_round_gives_the_metrics_worked_out_by_hand(tmp_path: Path) -> None:
    path = tmp_path / "round-0.mcap"
    write_round(path)
    log = read_round_log(path)
    assert log.complete and log.problem is None and log.meta is not None and log.meta["task"] == "h2r"
    assert timeline_from_log(log)[0] == (0.0, "idle")
    m = round_metrics("h2r", log, None)
    v = m.values
    assert set(m.sources.values()) == {"mcap"}
    assert v["duration_s"] == 10.0
    assert v["transfer_s"] == pytest.approx(3.5)  # ic_on at 5.0 to ic_off at 8.5
    assert v["signal_to_release_s"] == pytest.approx(3.0)  # signal 5.0, robot alone holds from 8.0
    assert v["peak_force_n"] == pytest.approx(4.0, abs=1e-9)  # the 50 N sample at 4 s is not in the transfer
    t = np.arange(500, 850) / RATE
    err = 0.001 + 0.004 * (np.array([force(x) for x in t]) > 1.0)
    assert v["gripper_error_rms_m"] == pytest.approx(float(np.sqrt(np.mean(err**2))))

    # Robot active: open_gripper [0.5, 1), move [1, 5), close_gripper [7, 7.5), retract [8.5, 10) = 6.5 s.
    assert v["robot_idle_pct"] == pytest.approx(35.0, abs=1e-9)
    # Human active: speed over +-0.05 s exceeds 0.05 m/s from 0.025 s before a move starts to 0.025 s
    # after it ends: [5.475, 6.925) and [7.975, 9.025), 2.5 s of 10 (100 Hz sampling: +-0.01 s per edge).
    assert v["human_idle_pct"] == pytest.approx(75.0, abs=0.5)
    # Both active: withdrawal during the retraction, [8.5, 9.025).
    assert v["concurrent_pct"] == pytest.approx(5.25, abs=0.25)
    # Functional delay: robot done at 5.0 -> human from 5.475; human done 6.925 -> robot at 7.0;
    # robot done 7.5 -> human from 7.975: 0.475 + 0.075 + 0.475 s. The idle start [0, 0.5) is not one.
    assert v["functional_delay_pct"] == pytest.approx(10.25, abs=0.4)


def test_untracked_samples_are_idle_and_threshold_is_a_setting(tmp_path: Path) -> None:
    path = tmp_path / "round-0.mcap"
    write_round(path)
    log = read_round_log(path)
    log.hand_tracked[(log.hand_t >= 5.0) & (log.hand_t < 7.0)] = False  # tracking lost during the reach
    starts, ends, active = hand_activity(log, MetricSettings())
    assert not active[(starts >= 5.0) & (starts < 7.0)].any()
    assert active[(starts > 8.1) & (starts < 8.9)].all()
    lazy = hand_activity(log, MetricSettings(hand_speed_threshold_mps=0.5))[2]
    assert not lazy.any()  # 0.2 m/s is below a 0.5 m/s threshold
    slow = read_round_log(path)  # the hand logged at 5 Hz: the window widens to the neighbours
    keep = np.arange(slow.hand_t.size) % 20 == 0
    slow.hand_t, slow.hand_p, slow.hand_tracked = (
        slow.hand_t[keep],
        slow.hand_p[keep],
        slow.hand_tracked[keep],
    )
    starts, ends, active = hand_activity(slow, MetricSettings(hand_max_gap_s=0.3))
    assert active[(starts > 5.7) & (starts < 6.6)].all() and not active[starts < 5.0].any()


def test_scan_matches_mcaps_own_non_seeking_reader_on_whole_and_cut_files(tmp_path: Path) -> None:
    path = tmp_path / "round-0.mcap"
    write_round(path)
    data = path.read_bytes()
    for cut in (len(data), len(data) - 5, len(data) * 2 // 3, len(data) // 3, 40, 3):
        part = tmp_path / f"cut-{cut}.mcap"
        part.write_bytes(data[:cut])
        with open(part, "rb") as f:
            ours = collect(iter(McapScan(f)))
        with open(part, "rb") as f:
            reader = NonSeekingReader(f, validate_crcs=True)
            theirs = collect(
                (c.topic, m.log_time, m.data) for _s, c, m in reader.iter_messages(log_time_order=False)
            )
        for topic in {m[0] for m in theirs} | {m[0] for m in ours}:  # each topic in file order
            assert [m for m in ours if m[0] == topic] == [m for m in theirs if m[0] == topic], (cut, topic)
        assert len(ours) == len(theirs)
        log = read_round_log(part)
        assert log.complete == (cut == len(data))
        assert sum(log.messages.values()) == len(theirs)


def test_damaged_file_falls_back_to_the_outcome_without_fluency_metrics(tmp_path: Path) -> None:
    whole = tmp_path / "whole.mcap"
    write_round(whole)
    path = tmp_path / "round-0.mcap"
    path.write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])  # the writer died half-way
    log = read_round_log(path)
    assert not log.complete and log.problem and log.last_t is not None and 1.0 < log.last_t < 10.0
    phase = {"open_gripper": "approach", "move_to_handover": "approach", "ic_off": "retraction",
             "retract": "retraction", "done": "end"}  # fmt: skip
    outcome = {"success": True, "duration_s": 10.0, "signal_t": 5.0, "release_t": 7.5, "peak_force_n": 3.9,
               "gripper_error_rms_m": 0.003,
               "timeline": [{"t": 0.0, "state": "idle", "phase": "approach"}]
               + [{"t": t, "state": s, "phase": phase.get(s, "transfer")} for t, s in STATES]}  # fmt: skip
    m = round_metrics("h2r", log, outcome)
    assert m.values["duration_s"] == 10.0 and m.sources["duration_s"] == "outcome"
    assert m.values["signal_to_release_s"] == 2.5 and m.values["peak_force_n"] == 3.9
    assert m.values["transfer_s"] == pytest.approx(3.5) and m.sources["transfer_s"] == "outcome"
    assert all(m.values[k] is None and m.sources[k] == "" for k in ("robot_idle_pct", "functional_delay_pct"))
    assert any("cut short" in n for n in m.notes)
    # no file at all: the same
    assert round_metrics("h2r", None, outcome).values["peak_force_n"] == 3.9
