"""Answers into the round's log (issue 19): once stored in answers.jsonl (the source of truth) they are
copied into the answered attempt's MCAP file on ``/answers``, atomically; a crash between the two is
repaired on the next open; a damaged file keeps the answer durable and warns; nothing else in the file
changes. Files are real round files (``RoundRecorder``), read back with mcap's reader."""

from __future__ import annotations

import json
import os
import struct
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from study import messages
from study.config import DEFAULT_STUDY
from study.overview import study_overview
from study.recorder import RecorderError, RoundRecorder, embed_answers, read_round
from study.store import StudyStore

ANSWERS = {"S1": 7, "S2": 8, "S3": 6}
OUTCOME = {"success": True, "reason": None, "failed_attempts": 0, "duration_s": 3.0}


def _record(path: Path, k: int) -> None:
    """A short round: meta, 3 s of /robot-like samples on /fsm and /tf, as the recorder writes them."""
    meta = {"participant": "P01", "round_index": k, "task": "r2h", "behaviour": "rigid", "seed": 1}
    with RoundRecorder(path, meta) as rec:
        for i in range(151):
            t = i * 0.02
            rec.log_transforms(t, [("world", "bar", [0.1 * t, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])])
        rec.log("/fsm", 3.0, {"t": 3.0, "from_state": "retract", "to_state": "done", "reason": "retracted"})


def _run(p, k: int) -> Path:  # type: ignore[no-untyped-def]
    a = p.begin_round(k)
    _record(a.mcap_path, k)
    p.record_outcome(k, a.attempt, OUTCOME)
    return a.mcap_path


def _topics(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    out: dict[str, list[tuple[int, bytes]]] = {}
    with open(path, "rb") as f:
        for _s, c, m in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(c.topic, []).append((m.log_time, m.data))
    return out


def _chunks(path: Path) -> list[tuple[int, int, int]]:
    """(first log time ns, last log time ns, messages) of each chunk, in file order."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return [
        (c.message_start_time, c.message_end_time, len(c.message_index_offsets))
        for c in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    ]


def test_answers_are_copied_into_the_round_file_and_nothing_else_changes(tmp_path: Path) -> None:
    store = StudyStore(tmp_path, DEFAULT_STUDY)
    with store.create_participant("P01") as p:
        path = _run(p, 0)
        before = _topics(path)
        chunks = _chunks(path)
        assert len(chunks) > 3  # the recorder closes a chunk each second of log time
        assert "/answers" not in before
        p.submit_answers(0, ANSWERS)
        assert not p.warnings
    after = _topics(path)
    assert {k: v for k, v in after.items() if k != "/answers"} == before  # every message, byte for byte
    # the same chunks (one second of log time each), then the answers' own
    assert _chunks(path) == [*chunks, (3_000_000_000, 3_000_000_000, 1)]
    ((t_ns, data),) = after["/answers"]
    line = json.loads((path.parent / "answers.jsonl").read_text().splitlines()[0])
    logged = json.loads(data)
    assert logged == {
        "questionnaire": "handover",
        "answers": ANSWERS,
        "round_index": 0,
        "attempt": 1,
        "answered_at": line["answered_at"],
    }
    assert t_ns == 3_000_000_000  # at the round's last log time: the timeline does not grow
    assert read_round(path)["/answers"][0][1]["answers"] == ANSWERS  # a complete, indexed file
    assert not list(path.parent.glob(".*.tmp"))
    # again: nothing to do, the file is left as it is
    stat = path.stat()
    rep = embed_answers(path, messages.Answers(**logged))
    assert not rep.written and path.stat().st_mtime_ns == stat.st_mtime_ns


def test_the_answers_are_appended_and_new_answers_replace_them(tmp_path: Path) -> None:
    """The first answers: the file's data section is kept byte for byte and one chunk is added (no
    message is decoded or re-encoded); other answers later (a repair): the file is rewritten with only
    those. Each file reads back whole through mcap's own readers, every CRC checked."""
    path = tmp_path / "round-0.mcap"
    _record(path, 0)
    old = path.read_bytes()
    before = _topics(path)
    first = messages.Answers(questionnaire="handover", answers=ANSWERS, round_index=0, attempt=1)
    assert embed_answers(path, first).written
    new = path.read_bytes()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    added = max(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    at = added.chunk_start_offset
    assert old[at] == 0x0F  # where the old file's data section ended (its DataEnd record) ...
    assert new[:at] == old[:at]  # ... everything before it is kept byte for byte, every chunk where it was
    assert set(added.message_index_offsets) == {
        c.id for c in summary.channels.values() if c.topic == "/answers"
    }
    second = messages.Answers(questionnaire="handover", answers={"S1": 1, "S2": 2, "S3": 3}, round_index=0)
    assert embed_answers(path, second).written
    after = _topics(path)
    assert {k: v for k, v in after.items() if k != "/answers"} == before
    ((_t, data),) = after["/answers"]
    assert json.loads(data)["answers"] == second.answers
    with open(path, "rb") as f:
        kinds = [type(r).__name__ for r in StreamReader(f, validate_crcs=True).records]
    assert kinds[0] == "Header" and kinds[-1] == "Footer" and "DataEnd" in kinds


def test_a_damaged_chunk_stops_the_append_and_a_file_without_a_data_crc_is_rewritten(tmp_path: Path) -> None:
    """Appending copies chunks without inflating them: the data-section CRC the recorder writes still
    catches a damaged byte (one line naming the file; the file is left as it was). A file without that
    CRC (recorded before it had one) takes the full rewrite, which checks every chunk's CRC."""
    path = tmp_path / "round-0.mcap"
    _record(path, 0)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    data = bytearray(path.read_bytes())
    first = min(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    at = first.chunk_start_offset + first.chunk_length - 3  # inside the chunk's compressed records
    damaged = bytes(data[:at]) + bytes([data[at] ^ 0xFF]) + bytes(data[at + 1 :])
    path.write_bytes(damaged)
    answers = messages.Answers(questionnaire="handover", answers=ANSWERS, round_index=0, attempt=1)
    with pytest.raises(RecorderError, match=r"round-0\.mcap: its data section does not match its CRC"):
        embed_answers(path, answers)
    assert path.read_bytes() == damaged and not list(tmp_path.glob(".*.tmp"))
    # the same file undamaged, its DataEnd's CRC zeroed (as files recorded without one have it)
    (summary_start,) = struct.unpack_from("<Q", data, len(data) - 8 - 29 + 9)  # the footer's first field
    data_end = summary_start - 13  # the DataEnd record: opcode, length 4, CRC
    assert data[data_end : data_end + 9] == bytes([0x0F, 4, 0, 0, 0, 0, 0, 0, 0])
    plain = bytes(data[: data_end + 9]) + b"\0\0\0\0" + bytes(data[data_end + 13 :])
    path.write_bytes(plain)
    assert embed_answers(path, answers).written
    ((_t, got),) = _topics(path)["/answers"]
    assert json.loads(got)["answers"] == ANSWERS


def test_a_crash_between_the_answer_and_its_copy_is_repaired_on_open(tmp_path: Path) -> None:
    store = StudyStore(tmp_path, DEFAULT_STUDY)
    with store.create_participant("P01") as p:
        path = _run(p, 0)
        pdir = p.dir
    # the state a crash leaves: the answer durable in answers.jsonl, the round file without it, and a
    # half-written copy beside it
    line = {"round": 0, "attempt": 1, "task": "r2h", "behaviour": "rigid", "repetition": 1,
            "questionnaire": "handover", "answers": ANSWERS, "answered_at": "2026-01-01T00:00Z"}  # fmt: skip
    (pdir / "answers.jsonl").write_text(json.dumps(line) + "\n")
    tmp = pdir / f".{path.name}.answers.tmp"
    tmp.write_bytes(path.read_bytes()[:500])
    assert "/answers" not in _topics(path)
    with store.open_participant("P01") as p:
        assert p.next_round() == 1 and not p.warnings
    assert json.loads(_topics(path)["/answers"][0][1])["answers"] == ANSWERS
    assert not tmp.exists()


def test_a_damaged_round_file_keeps_the_answer_and_says_so(tmp_path: Path) -> None:
    store = StudyStore(tmp_path, DEFAULT_STUDY)
    with store.create_participant("P01") as p:
        path = _run(p, 0)
        data = path.read_bytes()
        path.write_bytes(data[: len(data) - 40])  # its summary is gone
        p.submit_answers(0, ANSWERS)  # the answer is stored all the same
        assert p.next_round() == 1
        (warning,) = p.warnings
        assert path.name in warning and "answers not copied" in warning
    assert path.read_bytes() == data[: len(data) - 40]  # the damaged file is not touched
    lines = (path.parent / "answers.jsonl").read_text().splitlines()
    assert json.loads(lines[0])["answers"] == ANSWERS


def test_the_overview_reads_progress_outcomes_and_answers(tmp_path: Path) -> None:
    store = StudyStore(tmp_path, DEFAULT_STUDY)
    with store.create_participant("P01") as p:
        for k in range(12):
            _run(p, k)
            p.submit_answers(k, ANSWERS)
    with store.create_participant("P02") as p:
        _run(p, 0)
        p.submit_answers(0, ANSWERS)
        a = p.begin_round(1)  # an attempt that never finished (the run stopped)
        _record(a.mcap_path, 1)
        p.record_onboarding("practice", {"duration_s": 60.0, "grasps": 3, "ended_early": False})
    store.create_participant("P03").close()
    people = {x.participant: x for x in study_overview(store.study_dir)}
    assert [people[k].progress for k in ("P01", "P02", "P03")] == [
        "finished",
        "round 2 of 12",
        "not started (12 rounds)",
    ]
    assert people["P01"].finished and people["P01"].answered == 12 and people["P01"].practice == "skipped"
    assert people["P02"].practice == "done" and people["P03"].practice == "not yet"
    r1 = people["P02"].rounds[1]
    assert r1.final is not None and r1.final.outcome is None and r1.final.label == "interrupted"
    assert people["P02"].rounds[0].answers == ANSWERS and people["P02"].rounds[1].answers is None
    assert people["P01"].time_spent_s is not None and people["P01"].time_spent_s >= 0
    assert people["P03"].time_spent_s is None
    os.remove(store.study_dir / "P03" / "session.json")
    assert "P03" not in {x.participant for x in study_overview(store.study_dir)}


@pytest.mark.parametrize(
    "args",
    [
        ["review", "/no/such/study"],
        ["review", "STUDY", "--stills", "STUDY/x"],
        ["review", "STUDY", "--port", "70000"],
    ],
)
def test_review_refuses_bad_folders_in_one_line(tmp_path: Path, args: list[str]) -> None:
    import subprocess
    import sys

    (tmp_path / "st").mkdir()
    argv = [a.replace("STUDY", str(tmp_path / "st")) for a in args]
    out = subprocess.run(
        [sys.executable, "-m", "app.cli", *argv], capture_output=True, text=True, timeout=120,
        cwd=Path(__file__).resolve().parents[1],
    )  # fmt: skip
    assert out.returncode == 2 and out.stdout == ""
    (line,) = out.stderr.strip().splitlines()
    assert line.startswith("handover review: error:") and (
        "no such study folder" in line or "--stills" in line or "--port: expected a port" in line
    )
