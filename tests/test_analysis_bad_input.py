"""Bad input: damaged and missing MCAP files, unfinished participants, answers without a round, broken
sessions. The report names what is missing, analyses the rest, and the study folder stays untouched."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from study.analysis import analyze
from study.analysis.synthetic import build_study
from study.response_model import ResponseModel


def digest(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def damaged(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("studies")
    study_dir = build_study(
        root,
        np.random.default_rng(9),
        4,
        model=ResponseModel(effect=1.0),
        mcap=lambda pid, k: pid in ("P01", "P02"),
        rate_hz=20.0,
        answer=lambda pid, k: not (pid == "P03" and k >= 5),  # P03 stops after running round 5
    )
    cut = study_dir / "P01" / "round-3.mcap"
    cut.write_bytes(cut.read_bytes()[: cut.stat().st_size // 3])  # the writer died a third of the way
    (study_dir / "P02" / "round-5.mcap").unlink()
    with open(study_dir / "P03" / "answers.jsonl", "a") as f:  # answers for a round that never ran
        line = {"round": 9, "attempt": 1, "task": "r2h", "behaviour": "rigid", "repetition": 1,
                "questionnaire": "handover", "answers": {"S1": 5, "S2": 5, "S3": 5},
                "answered_at": "2025-01-01T00:00:00.000+00:00"}  # fmt: skip
        f.write(json.dumps(line) + "\n")
    with open(study_dir / "P04" / "answers.jsonl", "a") as f:
        f.write('{"round": 3, "attem')  # a torn last line
    (study_dir / "P05").mkdir()
    (study_dir / "P05" / "session.json").write_text("{broken")
    return study_dir


def test_report_says_what_is_missing_and_analyses_the_rest(damaged: Path, tmp_path: Path) -> None:
    before = digest(damaged)
    report = analyze(damaged, tmp_path / "out")
    assert digest(damaged) == before  # nothing in the study folder changed, was added or removed

    problems = "\n".join(report.problems)
    for expected in (
        "P05: skipped",
        "P01 round 3",
        "round-3.mcap is damaged or truncated",
        "P02: no MCAP file for round(s) 5",
        "P03: no MCAP file for any run round",
        "P03: unfinished: 5 of 12 rounds answered (not answered: 5-11)",
        "P03 round 5",
        "run (outcome recorded) but not answered",
        "P03 round 9",
        "answers without a run round (attempt 1 not started): ignored",
        "P04: answers.jsonl: line 13 is incomplete",
    ):
        assert expected in problems, expected
    md = (tmp_path / "out" / "report.md").read_text()
    assert all(p in md for p in report.problems)

    assert report.participants == ["P01", "P02", "P03", "P04"] and report.n_complete == 3
    # Table 1 counts every run round, the unanswered one of P03 included: 3 x 12 + 6
    assert sum(r.rounds for r in report.failures) == 42
    # the answers of P03's first five rounds are used; round 9's stray answers are not
    p03 = [r for r in report.rounds if r.participant == "P03"]
    assert [r.round_index for r in p03] == [0, 1, 2, 3, 4, 5]
    by_round = {(r.participant, r.round_index): r for r in report.rounds}
    damaged_round, missing_round = by_round[("P01", 3)], by_round[("P02", 5)]
    assert damaged_round.mcap == "damaged" and damaged_round.metrics.sources["duration_s"] == "outcome"
    assert damaged_round.metrics.values["robot_idle_pct"] is None
    assert missing_round.mcap == "missing" and missing_round.metrics.sources["peak_force_n"] == "outcome"
    assert by_round[("P01", 4)].metrics.sources["duration_s"] == "mcap"
    # pairs: a participant without both behaviours of a task drops out of that test only
    assert {t.n_pairs for t in report.questionnaire_tests} <= {3, 4}
    assert report.files["report.html"].stat().st_size > 0


def test_empty_or_missing_study_folder(tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    report = analyze(empty, tmp_path / "out")
    assert report.n_participants == 0 and report.questionnaire_tests == [] and report.rounds == []
    assert "nothing to analyse" in report.problems[0]
    assert report.figures["questionnaire"].n_axes >= 1 and report.files["report.md"].stat().st_size > 0
    with pytest.raises(FileNotFoundError, match="does not exist"):
        analyze(tmp_path / "nope", tmp_path / "out2")
    assert not (tmp_path / "out2").exists()
