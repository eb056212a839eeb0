"""Study analysis against merely reading its files: 10 participants x 12 rounds of ~30 s at 100 Hz.

The study is synthetic (:mod:`study.analysis.synthetic`): every round is recorded with the project's
``RoundRecorder`` (``/hand``, ``/object``, ``/robot`` at 100 Hz, ``/controller`` at 100 Hz during the
transfer, ``/fsm`` events) into a temporary folder, with outcomes and answers through ``StudyStore``.
Baseline: ``study.recorder.read_round`` on every round file (decoding every message). Measured in
one process, best of two.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from bench.common import Row, best_of
from study.analysis import analyze
from study.analysis.core import AnalysisSettings
from study.analysis.roundlog import read_round_log
from study.analysis.synthetic import OutcomeModel, build_study
from study.recorder import read_round
from study.response_model import ResponseModel

N_PARTICIPANTS = 10
RATE_HZ = 100.0


def run() -> list[Row]:
    rows: list[Row] = []
    with tempfile.TemporaryDirectory(prefix="bench-analysis-") as tmp:
        root = Path(tmp)
        study_dir = build_study(
            root / "studies",
            np.random.default_rng(1),
            N_PARTICIPANTS,
            model=ResponseModel(effect=1.0),
            outcomes=OutcomeModel(move_s=12.0),  # ~30 s rounds
            mcap=True,
            rate_hz=RATE_HZ,
        )
        files = sorted(study_dir.glob("*/round-*.mcap"))
        n_messages = 0
        sim_s = 0.0
        for f in files:
            log = read_round_log(f)
            n_messages += sum(log.messages.values())
            sim_s += log.last_t or 0.0
        n_all = sum(sum(len(v) for v in read_round(f).values()) for f in files)
        size_mb = sum(f.stat().st_size for f in files) / 1e6

        def read_all() -> None:
            for f in files:
                read_round(f)

        def scan_all() -> None:
            for f in files:
                read_round_log(f)

        def full() -> None:
            analyze(study_dir, root / "out")

        def answers_only() -> None:
            analyze(study_dir, root / "out-answers", AnalysisSettings(read_mcap=False))

        t_read = best_of(read_all, 2)
        t_scan = best_of(scan_all, 2)
        t_full = best_of(full, 2)
        t_answers = best_of(answers_only, 2)

    base = "read_round on every file"
    what = f"{len(files)} rounds, {sim_s / len(files):.0f} s each, {n_all / 1e6:.2f} M msgs, {size_mb:.0f} MB"
    rows.append(Row("analysis", f"read_round, every file ({what})", t_read, "s"))
    rows.append(
        Row(
            "analysis",
            "analyze(): whole report from the MCAP files",
            t_full,
            "s",
            t_full / t_read,
            base,
            "<= 1x",
        )
    )
    rows.append(
        Row(
            "analysis",
            f"the analysis' own reading (read_round_log, {n_messages / 1e6:.2f} M messages used)",
            t_scan,
            "s",
            t_scan / t_read,
            base,
        )
    )
    rows.append(Row("analysis", "analyze() per round", t_full / len(files) * 1e3, "ms/round"))
    rows.append(
        Row(
            "analysis",
            "analyze() without MCAP (answers + outcomes)",
            t_answers,
            "s",
            t_answers / t_full,
            "analyze()",
        )
    )
    rows.append(Row("analysis", "read_round throughput", n_all / t_read / 1e3, "k messages/s"))
    return rows
