"""Long-format CSV export of a study: one row per round per statement.

Columns (:data:`COLUMNS`): study, participant, round_index, task, behaviour, repetition, attempt,
outcome ("success" | "failure"), failure_reason, failed_attempts, statement, construct, answer,
answered_at (ISO 8601, UTC), round_duration_s.

- Answered rounds: one row per statement of the participant's questionnaire, for the attempt that
  was answered. Rounds that were run (an outcome recorded) but not answered yet get rows with an
  empty ``answer`` and ``answered_at``, so outcome counts include them. Rounds never run: no rows.
- ``round_duration_s``: the outcome's ``duration_s`` (sim time) when given, else the attempt's wall
  time from ``started_at`` to ``ended_at``.
- Rows are sorted by participant, round and statement order.

Only ``session.json`` and ``answers.jsonl`` are read, nothing in the study folder is written. A
participant whose files are missing or malformed is skipped and named in the returned warnings; a
bad answers line is skipped with a warning and the rest of that participant is exported.
"""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

from study.store import ANSWERS_FILE, SESSION_FILE, StoreError, load_session, read_answers_file

COLUMNS = (
    "study",
    "participant",
    "round_index",
    "task",
    "behaviour",
    "repetition",
    "attempt",
    "outcome",
    "failure_reason",
    "failed_attempts",
    "statement",
    "construct",
    "answer",
    "answered_at",
    "round_duration_s",
)


@dataclass(frozen=True)
class ExportReport:
    """Rows written, participants exported, and one warning per problem met."""

    csv_path: Path
    rows: int
    participants: int
    warnings: list[str] = field(default_factory=list)


def export_csv(study_dir: str | Path, csv_path: str | Path) -> ExportReport:
    """Write the long-format CSV of every participant folder in ``study_dir`` to ``csv_path``.

    The CSV is written to a temporary file and renamed, so a failed export leaves no partial file.
    ``csv_path`` must lie outside ``study_dir``.
    """
    study_dir, csv_path = Path(study_dir), Path(csv_path)
    if not study_dir.is_dir():
        raise FileNotFoundError(f"study folder {study_dir} does not exist")
    if csv_path.resolve().is_relative_to(study_dir.resolve()):
        raise ValueError(f"{csv_path}: the export must be written outside the study folder {study_dir}")
    warnings: list[str] = []
    rows: list[dict[str, Any]] = []
    exported = 0
    for pdir in sorted(p for p in study_dir.iterdir() if p.is_dir() and not p.name.startswith(".")):
        try:
            participant_rows, participant_warnings = _participant_rows(pdir)
        except StoreError as exc:
            warnings.append(f"{pdir.name}: skipped: {exc}")
            continue
        warnings += [f"{pdir.name}: {w}" for w in participant_warnings]
        rows += participant_rows
        exported += 1

    tmp = csv_path.with_name(csv_path.name + ".tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    os.replace(tmp, csv_path)
    return ExportReport(csv_path=csv_path, rows=len(rows), participants=exported, warnings=warnings)


def _participant_rows(pdir: Path) -> tuple[list[dict[str, Any]], list[str]]:
    session = load_session(pdir / SESSION_FILE)
    warnings: list[str] = []
    if session["participant"] != pdir.name:
        raise StoreError(f"{SESSION_FILE}: participant {session['participant']!r} does not match the folder")
    statements = session["questionnaire"].get("statements")
    if not isinstance(statements, list) or not all(
        isinstance(s, dict) and isinstance(s.get("id"), str) for s in statements
    ):
        raise StoreError(f"{SESSION_FILE}: questionnaire.statements: malformed")
    constructs = {s["id"]: str(s.get("construct", "")) for s in statements}
    if not (pdir / ANSWERS_FILE).exists():
        warnings.append(f"no {ANSWERS_FILE} (no round answered yet)")
    answered_lines, line_warnings = read_answers_file(pdir / ANSWERS_FILE)
    warnings += line_warnings
    answers = {}
    for a in answered_lines:
        if a.round_index in answers:
            warnings.append(f"{ANSWERS_FILE}: another answer for round {a.round_index} ignored")
        else:
            answers[a.round_index] = a

    rows = []
    schedule = session["schedule"]["rounds"]
    for k, scheduled in enumerate(schedule):
        attempts = session["rounds"][k]["attempts"]
        answered = answers.pop(k, None)
        if answered is not None:
            attempt = next((a for a in attempts if a["attempt"] == answered.attempt), None)
            if attempt is None or attempt.get("outcome") is None:
                warnings.append(f"round {k}: answered attempt {answered.attempt} has no outcome; skipped")
                continue
        else:
            attempt = next((a for a in reversed(attempts) if a.get("outcome") is not None), None)
            if attempt is None:
                continue  # never run
        outcome = attempt["outcome"]
        base = {
            "study": session["study"],
            "participant": session["participant"],
            "round_index": k,
            "task": scheduled["task"],
            "behaviour": scheduled["behaviour"],
            "repetition": scheduled["repetition"],
            "attempt": attempt["attempt"],
            "outcome": "success" if outcome.get("success") is True else "failure",
            "failure_reason": "" if outcome.get("success") is True else (outcome.get("reason") or ""),
            "failed_attempts": outcome.get("failed_attempts", ""),
            "round_duration_s": _duration(attempt),
        }
        if answered is None:
            rows += [
                {**base, "statement": sid, "construct": c, "answer": "", "answered_at": ""}
                for sid, c in constructs.items()
            ]
            continue
        for sid, construct in constructs.items():
            if sid not in answered.answers:
                warnings.append(f"round {k}: no answer for {sid}")
            rows.append(
                {
                    **base,
                    "statement": sid,
                    "construct": construct,
                    "answer": answered.answers.get(sid, ""),
                    "answered_at": answered.answered_at,
                }
            )
    for k in sorted(answers):
        warnings.append(f"{ANSWERS_FILE}: answer for round {k}, which is not in the schedule, ignored")
    return rows, warnings


def _duration(attempt: dict[str, Any]) -> float | str:
    duration = attempt["outcome"].get("duration_s")
    if isinstance(duration, int | float) and not isinstance(duration, bool):
        return float(duration)
    try:
        started = datetime.fromisoformat(attempt["started_at"])
        ended = datetime.fromisoformat(attempt["ended_at"])
    except (TypeError, ValueError):
        return ""
    return (ended - started).total_seconds()
