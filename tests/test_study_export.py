"""Long-format CSV export: rows and columns, partial participants, bad files, read-only study folder."""

import csv
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest

from study.config import DEFAULT_STUDY
from study.export import COLUMNS, export_csv
from study.store import StudyStore


class FakeClock:
    def __init__(self) -> None:
        self.t = datetime(2025, 3, 1, 12, 0, tzinfo=UTC)

    def __call__(self) -> datetime:
        self.t += timedelta(seconds=10)
        return self.t


def build_study(root: Path) -> Path:
    store = StudyStore(root, DEFAULT_STUDY, clock=FakeClock())
    with store.create_participant("P01") as p:  # complete, one interrupted round, one failure
        for k in range(12):
            attempt = p.begin_round(k)
            if k == 4:
                attempt = p.begin_round(k)
            success = k != 7
            p.record_outcome(
                k,
                attempt.attempt,
                {
                    "success": success,
                    "reason": None if success else "bar dropped",
                    "failed_attempts": int(not success),
                    "duration_s": 20.0 + k,
                },
            )
            p.submit_answers(k, {"S1": k % 9 + 1, "S2": 5, "S3": 9})
    with store.create_participant("P02") as p:  # two answered rounds, a third run but unanswered
        for k in range(3):
            attempt = p.begin_round(k)
            p.record_outcome(k, attempt.attempt, {"success": True})
            if k < 2:
                p.submit_answers(k, {"S1": 2, "S2": 3, "S3": 4})
    with store.create_participant("P03"):  # created, nothing run
        pass
    study_dir = store.study_dir
    (study_dir / "P04").mkdir()  # no session.json
    (study_dir / "P05").mkdir()
    (study_dir / "P05" / "session.json").write_text("{broken")
    return study_dir


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_export_rows_columns_and_warnings(tmp_path: Path) -> None:
    study_dir = build_study(tmp_path / "studies")
    before = snapshot(study_dir)
    report = export_csv(study_dir, tmp_path / "out.csv")
    assert snapshot(study_dir) == before  # the study folder is only read
    with open(tmp_path / "out.csv", newline="") as f:
        reader = csv.DictReader(f)
        assert tuple(reader.fieldnames or ()) == COLUMNS
        rows = list(reader)
    assert report.rows == len(rows) == 12 * 3 + 3 * 3
    assert report.participants == 3
    assert any(w.startswith("P04: skipped") and "session.json" in w for w in report.warnings)
    assert any(w.startswith("P05: skipped") and "not valid JSON" in w for w in report.warnings)

    p1 = [r for r in rows if r["participant"] == "P01"]
    assert [(r["round_index"], r["statement"]) for r in p1[:4]] == [
        ("0", "S1"),
        ("0", "S2"),
        ("0", "S3"),
        ("1", "S1"),
    ]
    assert [r["construct"] for r in p1[:3]] == ["fluency", "satisfaction", "team work"]
    first = p1[0]
    assert first["study"] == "handover-microgravity"
    assert first["outcome"] == "success" and first["failure_reason"] == "" and first["failed_attempts"] == "0"
    assert first["answer"] == "1" and first["round_duration_s"] == "20.0"
    assert datetime.fromisoformat(first["answered_at"]).tzinfo is not None
    failed = [r for r in p1 if r["round_index"] == "7"]
    assert {(r["outcome"], r["failure_reason"], r["failed_attempts"]) for r in failed} == {
        ("failure", "bar dropped", "1")
    }
    assert {r["attempt"] for r in p1 if r["round_index"] == "4"} == {"2"}
    counts: dict[tuple[str, str], int] = {}
    for r in p1:
        counts[(r["task"], r["behaviour"])] = counts.get((r["task"], r["behaviour"]), 0) + 1
    assert set(counts.values()) == {6}  # 2 repetitions x 3 statements per condition
    assert sorted({r["repetition"] for r in p1}) == ["1", "2"]

    p2 = [r for r in rows if r["participant"] == "P02"]
    assert [r["answer"] for r in p2 if r["round_index"] == "2"] == ["", "", ""]  # run, not answered
    assert [r["answer"] for r in p2 if r["round_index"] == "1"] == ["2", "3", "4"]
    assert float(p2[0]["round_duration_s"]) == 10.0  # no duration_s: wall time begin -> outcome


def test_a_bad_answer_line_is_reported_and_the_rest_exported(tmp_path: Path) -> None:
    study_dir = build_study(tmp_path / "studies")
    with open(study_dir / "P02" / "answers.jsonl", "rb+") as f:
        lines = f.read().splitlines(keepends=True)
        f.seek(0)
        f.truncate()
        f.write(b"{garbage}\n" + lines[1])
    report = export_csv(study_dir, tmp_path / "out.csv")
    assert any(w.startswith("P02: answers.jsonl: line 1 skipped") for w in report.warnings)
    with open(tmp_path / "out.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["participant"] == "P02"]
    assert [r["answer"] for r in rows if r["round_index"] == "0"] == ["", "", ""]
    assert [r["answer"] for r in rows if r["round_index"] == "1"] == ["2", "3", "4"]


def test_export_refuses_to_write_inside_the_study_folder(tmp_path: Path) -> None:
    study_dir = build_study(tmp_path / "studies")
    before = snapshot(study_dir)
    with pytest.raises(ValueError, match="outside the study folder"):
        export_csv(study_dir, study_dir / "out.csv")
    assert snapshot(study_dir) == before
