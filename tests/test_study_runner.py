"""The headless study runner: rounds in schedule order, outcomes, answers, meta, pacing, resume, seeds."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from app.cli import main
from app.handover.config import HandoverConfig, load_config
from app.study_runner import (
    Progress,
    answers_for,
    hand_params,
    open_or_create,
    open_store,
    rater,
    response_model,
    round_seed,
    run_paced,
    run_participant,
    run_round,
    study_config_for,
)
from study.config import DEFAULT_STUDY
from study.recorder import CHANNELS as RECORDER_CHANNELS
from study.recorder import read_round

STUDY_TOML = """
name = "tiny"
tasks = ["h2r"]
behaviours = ["rigid", "compliant"]
repetitions = 1
scheme = "blocked"
questionnaire = "handover.toml"
seed = 7
"""
# every standard channel but /answers (answers live in answers.jsonl only)
CHANNELS = set(RECORDER_CHANNELS) - {"/answers"}


class FakeClock:
    """Wall clock (s) that only moves when the runner sleeps: pacing becomes exact and instant."""

    def __init__(self) -> None:
        self.now = 100.0
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.now

    def sleep(self, dt: float) -> None:
        assert dt > 0
        self.sleeps.append(dt)
        self.now += dt


@pytest.fixture
def files(tmp_path: Path, fast_round_toml: str) -> tuple[Path, Path]:
    study = tmp_path / "tiny.toml"
    study.write_text(STUDY_TOML)
    cfg = tmp_path / "fast.toml"
    cfg.write_text(fast_round_toml)
    return study, cfg


def open_p01(tmp_path: Path, study_file: Path):  # type: ignore[no-untyped-def]
    study_dir = tmp_path / "tiny"
    store = open_store(study_dir, study_config_for(study_dir, study_file))
    p, _ = open_or_create(store, "P01")
    return p


def test_rounds_store_outcome_answers_and_meta_paced_on_the_clock(tmp_path: Path, files) -> None:  # type: ignore[no-untyped-def]
    study_file, cfg_file = files
    cfg = load_config(cfg_file)
    clock = FakeClock()
    seen: list[Progress] = []
    with open_p01(tmp_path, study_file) as p:
        reports = run_participant(
            p,
            cfg=cfg,
            pace=0.5,
            clock=clock,
            sleep=clock.sleep,
            on_progress=seen.append,
            progress_every_s=1.0,
        )
        assert p.next_round() is None
        session = json.loads((p.dir / "session.json").read_text())
        lines = [json.loads(line) for line in (p.dir / "answers.jsonl").read_text().splitlines()]
        seed, schedule = p.seed, p.schedule
    assert [r.round_index for r in reports] == [0, 1] and all(r.attempt == 1 for r in reports)
    assert {r.behaviour for r in reports} == {"rigid", "compliant"}
    for r, line, entry in zip(reports, lines, session["rounds"], strict=True):
        assert r.outcome["success"], r.outcome["reason"]
        (attempt,) = entry["attempts"]
        assert attempt["outcome"] == r.outcome  # what the store holds is what the round gave
        assert line["round"] == r.round_index and line["attempt"] == 1 and line["answers"] == r.answers
        assert (line["task"], line["behaviour"]) == (schedule[r.round_index].task, r.behaviour)
        assert set(r.answers) == {"S1", "S2", "S3"} and all(1 <= v <= 9 for v in r.answers.values())
        # paced at 0.5 wall s per sim s on the injected clock: the wall time is half the sim time
        assert r.wall_s == pytest.approx(0.5 * r.outcome["duration_s"], abs=0.011)
        log = read_round(r.mcap_path)
        assert set(log) == CHANNELS  # /answers lives in answers.jsonl only (module docs)
        meta = log["/meta"][0][1]
        assert meta["participant"] == "P01" and meta["round_index"] == r.round_index
        assert meta["attempt"] == 1 and meta["task"] == "h2r" and meta["behaviour"] == r.behaviour
        assert meta["seed"] == round_seed(seed, r.round_index) and meta["participant_seed"] == seed
        assert meta["config"] == json.loads(json.dumps(cfg.to_dict()))
        assert meta["hand"]["reaction_s"] == hand_params(seed).reaction_s
    # the clock never ran ahead of the pace, and progress came every sim second, then at the end
    assert all(dt < 0.02 for dt in clock.sleeps)
    for r in reports:
        mine = [s for s in seen if s.round_index == r.round_index]
        assert [s.t_s for s in mine[:3]] == pytest.approx([1.0, 2.0, 3.0])
        assert all(s.flushed_s <= s.t_s for s in mine)
        assert mine[-1].t_s == mine[-1].flushed_s == r.outcome["duration_s"]  # closed: all of it


def test_interrupted_round_is_rerun_as_a_new_attempt_with_the_same_hand(tmp_path: Path, files) -> None:  # type: ignore[no-untyped-def]
    study_file, cfg_file = files
    cfg = load_config(cfg_file)

    class Interrupt(Exception):
        pass

    def interrupt_at_3s(pr: Progress) -> None:
        if pr.t_s >= 3.0:
            raise Interrupt

    with open_p01(tmp_path, study_file) as p:
        with pytest.raises(Interrupt):
            run_round(p, 0, cfg=cfg, on_progress=interrupt_at_3s)
        assert p.next_round() == 0
        (first,) = p.attempts(0)
        assert first.outcome is None and first.mcap_path.name == "round-0.mcap"
        reports = run_participant(p, cfg=cfg, max_rounds=1)  # resumes at round 0, attempt 2
        assert [(r.round_index, r.attempt) for r in reports] == [(0, 2)]
        assert reports[0].mcap_path.name == "round-0.a2.mcap"
        assert p.next_round() == 1
        assert [a.attempt for a in p.attempts(0)] == [1, 2]
        (line,) = p.answers()
        assert (line.round_index, line.attempt) == (0, 2)
    # the interrupted attempt's file was closed (complete, readable) and is kept
    killed = read_round(tmp_path / "tiny" / "P01" / "round-0.mcap")
    rerun = read_round(tmp_path / "tiny" / "P01" / "round-0.a2.mcap")
    assert 2.9 < killed["/robot"][-1][0] <= 3.0
    assert killed["/meta"][0][1]["attempt"] == 1 and rerun["/meta"][0][1]["attempt"] == 2
    # a re-run of a round replays the same virtual hand (the seed is per participant and round)
    n = len(killed["/hand"])
    assert killed["/hand"] == rerun["/hand"][:n]
    assert killed["/meta"][0][1]["seed"] == rerun["/meta"][0][1]["seed"]


def test_run_participant_cli_creates_resumes_and_reports(tmp_path: Path, files, capsys) -> None:  # type: ignore[no-untyped-def]
    study_file, cfg_file = files
    study_dir = tmp_path / "tiny"
    args = ["run-participant", str(study_dir), "P07", "--study", str(study_file), "--config", str(cfg_file)]
    assert main([*args, "--rounds", "1", "--progress-every", "2"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("participant P07 created (index 0, seed ") and out[0].endswith("next round 0")
    progress = [line for line in out if line.startswith("progress ")]
    assert progress[0] == "progress round=0 attempt=1 t=2.000 flushed=2.000"
    assert out[-2].startswith("round 0 attempt 1: h2r/") and "-> success (delivered)" in out[-2]
    assert out[-1] == "participant P07: 1/2 rounds answered, next round 1"
    # resumed without --study: the folder's participants tell the design
    assert (
        main(["run-participant", str(study_dir), "P07", "--config", str(cfg_file), "--progress-every", "0"])
        == 0
    )
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("participant P07 opened") and out[0].endswith("next round 1")
    assert out[1].startswith("round 1 attempt 1: h2r/") and out[-1] == "participant P07: 2/2 rounds answered"
    # nothing left to do
    assert main(["run-participant", str(study_dir), "P07"]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == "participant P07: 2/2 rounds answered"
    # a bad pace and another design in the same folder are refused with one line
    assert main([*args, "--pace", "-1"]) == 2
    assert "--pace" in capsys.readouterr().err
    other = tmp_path / "other.toml"
    other.write_text(STUDY_TOML.replace("seed = 7", "seed = 8"))
    assert main(["run-participant", str(study_dir), "P08", "--study", str(other)]) == 2
    err = capsys.readouterr().err
    assert "another study design" in err and "seed: 7 -> 8" in err
    assert not (study_dir / "P08").exists()


def test_study_config_comes_from_the_file_the_folder_or_the_default(tmp_path: Path, files) -> None:  # type: ignore[no-untyped-def]
    study_file, _ = files
    assert study_config_for(tmp_path / "fresh") == replace(DEFAULT_STUDY, name="fresh")
    cfg = study_config_for(tmp_path / "tiny", study_file, seed=11)
    assert cfg.name == "tiny" and cfg.seed == 11 and cfg.tasks == ("h2r",)
    store = open_store(tmp_path / "tiny", cfg)
    store.create_participant("P01").close()
    assert study_config_for(tmp_path / "tiny") == cfg  # from the participant's session.json
    with pytest.raises(ValueError, match="another study design"):
        study_config_for(tmp_path / "tiny", study_file)  # seed 7, not 11
    with pytest.raises(ValueError, match="name"):
        study_config_for(tmp_path / "bad.name")


def test_hand_and_answers_are_seeded_per_participant_and_round() -> None:
    a, b = DEFAULT_STUDY.participant_seed(0), DEFAULT_STUDY.participant_seed(1)
    assert hand_params(a) == hand_params(a) and hand_params(a) != hand_params(b)
    assert round_seed(a, 0) != round_seed(a, 1) != round_seed(b, 1)
    from study.questionnaire import load_questionnaire

    q = load_questionnaire("handover.toml")
    model = response_model(q, effect=8.0, participant_sd=0.0, noise_sd=0.0)
    who = rater(model, a, ["h2r"])
    ok = {"success": True, "reason": "delivered", "failed_attempts": 0}
    rigid = answers_for(model, who, a, 0, "h2r", "rigid", ok)
    compliant = answers_for(model, who, a, 1, "h2r", "compliant", ok)
    assert rigid == {"S1": 9, "S2": 9, "S3": 9} and compliant == {"S1": 2, "S2": 2, "S3": 2}  # 6 +- 4
    failed = answers_for(model, who, a, 0, "h2r", "rigid", {**ok, "success": False, "failed_attempts": 2})
    assert failed["S1"] < rigid["S1"]  # the failure penalty
    noisy = response_model(q, effect=0.0)
    assert answers_for(noisy, rater(noisy, a, ["h2r"]), a, 3, "h2r", "rigid", ok) == answers_for(
        noisy, rater(noisy, a, ["h2r"]), a, 3, "h2r", "rigid", ok
    )


def test_pace_zero_never_sleeps_and_bad_pace_is_refused(files) -> None:  # type: ignore[no-untyped-def]
    from app.handover.participant import VirtualParticipant
    from app.handover.runner import RoundRunner, virtual_driver

    cfg = HandoverConfig(round_timeout_s=0.5)  # ends the round early
    vp = VirtualParticipant("h2r", hand_params(1))
    hp, hq, _ = vp.start_pose()
    runner = RoundRunner("h2r", "rigid", cfg=cfg, hand_start=(hp, hq))
    clock = FakeClock()
    with pytest.raises(ValueError, match="pace"):
        run_paced(runner, virtual_driver("h2r", runner, vp), pace=-0.1)
    out = run_paced(runner, virtual_driver("h2r", runner, vp), pace=0.0, clock=clock, sleep=clock.sleep)
    assert clock.sleeps == [] and runner.finished and not out["success"]
    assert out["duration_s"] <= 1.5 + 0.011  # the FSM's round timeout, or the headless limit after it
