"""The analysis of a study folder: descriptives, paired tests, failures, objective metrics, report.

:func:`analyze` reads the study (never writing to it), computes every table, draws the figures and
writes them with ``report.md`` and a self-contained ``report.html`` into ``out_dir``. The unit of
analysis is the participant: the repetitions of a condition are averaged per participant first
(the mean of the answered ones), and rigid is compared with compliant on those paired means.
"""

from __future__ import annotations

import math
import os
import platform
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from importlib import metadata
from pathlib import Path
from typing import Literal

import matplotlib
import numpy as np
import scipy

from study.analysis.figures import FigureInfo, metrics_figure, questionnaire_figure, render
from study.analysis.load import RoundData, StudyData, load_study_data, ranges
from study.analysis.metrics import METRICS, MetricSettings, RoundMetrics, round_metrics
from study.analysis.report import write_outputs
from study.analysis.roundlog import RoundLog, read_round_log
from study.analysis.stats import WilcoxonMethod, ZeroMethod, holm, paired_t, signed_rank


@dataclass(frozen=True)
class AnalysisSettings:
    """Choices of the analysis. ``compare = (a, b)``: tests use ``d = a - b`` per participant.
    ``metric_family``: Holm families of the objective-metric tests: each metric across the tasks
    ("metric", default) or all metric tests together ("all"); the questionnaire tests are always
    one family."""

    wilcoxon_method: WilcoxonMethod = "auto"
    zero_method: ZeroMethod = "wilcox"
    alpha: float = 0.05
    compare: tuple[str, str] = ("rigid", "compliant")
    metric_family: Literal["metric", "all"] = "metric"
    read_mcap: bool = True
    metrics: MetricSettings = field(default_factory=MetricSettings)
    dpi: int = 120


@dataclass(frozen=True)
class DescriptiveRow:
    """Mean and SD of one measure in one condition. ``mean``/``sd``: over the per-participant means
    (N = ``n_participants``, SD with N - 1); ``*_values``: over every single value (answers or rounds)."""

    task: str
    behaviour: str
    measure: str
    n_participants: int
    mean: float
    sd: float
    n_values: int
    mean_values: float
    sd_values: float


@dataclass(frozen=True)
class PairedTestRow:
    """Rigid vs compliant for one task and measure, on per-participant means (``d = a - b``).

    Wilcoxon: ``w_plus``/``w_minus`` rank sums, ``statistic`` = min of the two, ``p_wilcoxon``,
    ``method`` (exact / asymptotic / none), ``n_zero`` zero differences, ``ties``; effect size
    ``rank_biserial``. Paired t: ``t``, ``df``, ``p_t``, the 95 % CI of the mean difference, Cohen's
    ``dz``. ``p_holm`` / ``p_t_holm``: Holm-adjusted within ``holm_family`` ("name (size)").
    """

    family: str
    task: str
    measure: str
    n_pairs: int
    mean_a: float
    mean_b: float
    mean_diff: float
    median_diff: float
    w_plus: float
    w_minus: float
    statistic: float
    p_wilcoxon: float
    method: str
    zero_method: str
    n_zero: int
    ties: bool
    rank_biserial: float
    t: float
    df: float
    p_t: float
    ci_low: float
    ci_high: float
    dz: float
    p_holm: float = math.nan
    p_t_holm: float = math.nan
    holm_family: str = ""


@dataclass(frozen=True)
class FailureRow:
    """Table 1: failed handovers of one condition. ``failed_attempts``: sum of the outcomes'
    failed transfer attempts; ``failed_rounds``: rounds whose outcome is not a success."""

    task: str
    behaviour: str
    rounds: int
    failed_rounds: int
    failed_attempts: int
    reasons: dict[str, int]


@dataclass(frozen=True)
class RoundRow:
    """One run round: identity, outcome, the state of its MCAP file and its metrics."""

    participant: str
    round_index: int
    task: str
    behaviour: str
    repetition: int
    attempt: int
    success: bool
    reason: str
    failed_attempts: int
    mcap: str  # "complete", "damaged", "missing", "not read"
    metrics: RoundMetrics


@dataclass
class AnalysisReport:
    """Everything :func:`analyze` computed and wrote. ``files``: name -> path of each output."""

    study_dir: Path
    out_dir: Path
    study: str
    participants: list[str]
    n_complete: int
    tasks: list[str]
    behaviours: list[str]
    statements: list[str]
    problems: list[str]
    questionnaire: list[DescriptiveRow]
    questionnaire_tests: list[PairedTestRow]
    failures: list[FailureRow]
    rounds: list[RoundRow]
    metric_summary: list[DescriptiveRow]
    metric_tests: list[PairedTestRow]
    figures: dict[str, FigureInfo]
    versions: dict[str, str]
    settings: AnalysisSettings
    files: dict[str, Path] = field(default_factory=dict)

    @property
    def n_participants(self) -> int:
        return len(self.participants)

    def test(self, task: str, measure: str, family: str = "questionnaire") -> PairedTestRow:
        """The paired test of ``task`` and ``measure`` (statement id or metric name)."""
        rows = self.questionnaire_tests if family == "questionnaire" else self.metric_tests
        for r in rows:
            if r.task == task and r.measure == measure:
                return r
        raise KeyError((family, task, measure))

    def failure(self, task: str, behaviour: str) -> FailureRow:
        for r in self.failures:
            if r.task == task and r.behaviour == behaviour:
                return r
        raise KeyError((task, behaviour))

    def summary(self) -> str:
        """A few lines for a terminal: N, rounds, files, problems."""
        lines = [
            f"study {self.study}: {self.n_participants} participant(s) ({self.n_complete} complete), "
            f"{len(self.rounds)} run round(s)",
            f"report: {self.files.get('report.html', self.out_dir)}",
        ]
        if self.problems:
            lines.append(f"{len(self.problems)} problem(s) noted in the report, e.g. {self.problems[0]}")
        return "\n".join(lines)


def versions() -> dict[str, str]:
    """Versions of the statistics stack (written into the report)."""

    def dist(name: str) -> str:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return "unknown"

    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "matplotlib": matplotlib.__version__,
        "mcap": dist("mcap"),
        "zerog-handover": dist("zerog-handover"),
    }


# -- aggregation ------------------------------------------------------------------------------------


def _mean_sd(values: Sequence[float]) -> tuple[float, float]:
    a = np.asarray([v for v in values if v is not None and math.isfinite(v)], float)
    if a.size == 0:
        return math.nan, math.nan
    return float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else math.nan


def participant_means(
    values: Iterable[tuple[str, str, str, str, float]],
) -> dict[tuple[str, str, str], dict[str, float]]:
    """(participant, task, behaviour, measure, value) -> {(task, behaviour, measure): {pid: mean}}."""
    acc: dict[tuple[str, str, str], dict[str, list[float]]] = {}
    for pid, task, behaviour, measure, v in values:
        if v is None or not math.isfinite(v):
            continue
        acc.setdefault((task, behaviour, measure), {}).setdefault(pid, []).append(float(v))
    return {key: {pid: float(np.mean(vs)) for pid, vs in per.items()} for key, per in acc.items()}


def _descriptives(
    raw: list[tuple[str, str, str, str, float]],
    means: dict[tuple[str, str, str], dict[str, float]],
    tasks: Sequence[str],
    behaviours: Sequence[str],
    measures: Sequence[str],
) -> list[DescriptiveRow]:
    rows = []
    for task in tasks:
        for b in behaviours:
            for m in measures:
                pm = list(means.get((task, b, m), {}).values())
                vals = [v for _p, t, bb, mm, v in raw if (t, bb, mm) == (task, b, m) and v is not None]
                mean, sd = _mean_sd(pm)
                mean_v, sd_v = _mean_sd(vals)
                rows.append(DescriptiveRow(task, b, m, len(pm), mean, sd, len(vals), mean_v, sd_v))
    return rows


def paired_tests(
    family: str,
    means: dict[tuple[str, str, str], dict[str, float]],
    tasks: Sequence[str],
    measures: Sequence[str],
    settings: AnalysisSettings,
    per_measure: bool = False,
) -> list[PairedTestRow]:
    """One test per (task, measure) over participants with both behaviours. Holm-adjusted within
    the family: all the tests, or (``per_measure``) the tests of each measure across the tasks."""
    a, b = settings.compare
    rows: list[PairedTestRow] = []
    for task in tasks:
        for m in measures:
            ma, mb = means.get((task, a, m), {}), means.get((task, b, m), {})
            pids = sorted(set(ma) & set(mb))
            xa = np.array([ma[p] for p in pids], float)
            xb = np.array([mb[p] for p in pids], float)
            d = xa - xb
            if d.size == 0:
                continue
            w = signed_rank(d, method=settings.wilcoxon_method, zero_method=settings.zero_method)
            t = paired_t(d)
            rows.append(
                PairedTestRow(
                    family=family,
                    task=task,
                    measure=m,
                    n_pairs=len(pids),
                    mean_a=float(xa.mean()),
                    mean_b=float(xb.mean()),
                    mean_diff=float(d.mean()),
                    median_diff=float(np.median(d)),
                    w_plus=float(w.w_plus),
                    w_minus=float(w.w_minus),
                    statistic=float(w.statistic),
                    p_wilcoxon=float(w.pvalue),
                    method=str(w.method),
                    zero_method=w.zero_method,
                    n_zero=int(w.n_zero),
                    ties=bool(w.ties),
                    rank_biserial=float(w.rank_biserial),
                    t=float(t.t),
                    df=float(t.df),
                    p_t=float(t.pvalue),
                    ci_low=float(t.ci_low),
                    ci_high=float(t.ci_high),
                    dz=float(t.dz),
                )
            )
    groups: dict[str, list[int]] = {}
    for i, r in enumerate(rows):
        groups.setdefault(f"{family}:{r.measure}" if per_measure else family, []).append(i)
    for name, idx in groups.items():
        p_holm = holm([rows[i].p_wilcoxon for i in idx])
        p_t_holm = holm([rows[i].p_t for i in idx])
        for i, ph, pth in zip(idx, p_holm, p_t_holm, strict=True):
            rows[i] = replace(
                rows[i], p_holm=float(ph), p_t_holm=float(pth), holm_family=f"{name} ({len(idx)})"
            )
    return rows


def failure_table(
    rounds: Sequence[RoundData], tasks: Sequence[str], behaviours: Sequence[str]
) -> list[FailureRow]:
    """Table 1 from the recorded outcomes of the run rounds (module docs of :mod:`study.analysis`)."""
    rows = []
    for task in tasks:
        for b in behaviours:
            cell = [r for r in rounds if r.task == task and r.behaviour == b]
            reasons: dict[str, int] = {}
            failed = 0
            attempts = 0
            for r in cell:
                fa = r.outcome.get("failed_attempts", 0)
                attempts += fa if isinstance(fa, int) and not isinstance(fa, bool) and fa > 0 else 0
                if r.outcome.get("success") is not True:
                    failed += 1
                    reason = str(r.outcome.get("reason") or "unknown")
                    reasons[reason] = reasons.get(reason, 0) + 1
            rows.append(FailureRow(task, b, len(cell), failed, attempts, dict(sorted(reasons.items()))))
    return rows


# -- the whole analysis ---------------------------------------------------------------------------------


def _read_logs(data: StudyData, settings: AnalysisSettings) -> tuple[list[RoundRow], list[str]]:
    problems: list[str] = []
    rows: list[RoundRow] = []
    missing: dict[str, list[int]] = {}
    for r in data.rounds:
        where = f"{r.participant} round {r.round_index} ({r.task}/{r.behaviour})"
        log: RoundLog | None = None
        state = "not read"
        if settings.read_mcap:
            if not r.mcap_path.is_file():
                state = "missing"
                missing.setdefault(r.participant, []).append(r.round_index)
            else:
                try:
                    log = read_round_log(r.mcap_path)
                except OSError as exc:
                    state = "missing"
                    problems.append(
                        f"{where}: {r.mcap_path.name} unreadable ({exc}): metrics from the outcome"
                    )
                else:
                    state = "complete" if log.complete else "damaged"
                    if not log.complete:
                        problems.append(
                            f"{where}: {r.mcap_path.name} is damaged or truncated ({log.problem}); "
                            f"{sum(log.messages.values())} messages read up to t = "
                            f"{(log.last_t or 0.0):.2f} s"
                        )
                    if log.bad_messages:
                        problems.append(f"{where}: {log.bad_messages} undecodable message(s) skipped")
                    meta = log.meta or {}
                    for key, expected in (
                        ("task", r.task),
                        ("behaviour", r.behaviour),
                        ("round_index", r.round_index),
                    ):
                        if key in meta and meta[key] != expected:
                            problems.append(
                                f"{where}: {r.mcap_path.name} /meta {key} is {meta[key]!r}, "
                                f"expected {expected!r}"
                            )
        m = round_metrics(r.task, log, r.outcome, settings.metrics)
        if log is not None and m.unknown_states:
            problems.append(
                f"{where}: FSM states not classified as robot active or idle: {', '.join(m.unknown_states)}"
            )
        fa = r.outcome.get("failed_attempts", 0)
        rows.append(
            RoundRow(
                participant=r.participant,
                round_index=r.round_index,
                task=r.task,
                behaviour=r.behaviour,
                repetition=r.repetition,
                attempt=r.attempt,
                success=r.outcome.get("success") is True,
                reason=str(r.outcome.get("reason") or ""),
                failed_attempts=fa if isinstance(fa, int) and not isinstance(fa, bool) else 0,
                mcap=state,
                metrics=m,
            )
        )
    for pid, ks in missing.items():
        n_run = sum(1 for r in data.rounds if r.participant == pid)
        which = "any run round" if len(ks) == n_run else f"round(s) {ranges(ks)}"
        problems.append(f"{pid}: no MCAP file for {which}: metrics from the outcome, no fluency metrics")
    return rows, problems


def analyze(
    study_dir: str | Path, out_dir: str | Path, settings: AnalysisSettings | None = None
) -> AnalysisReport:
    """Analyse the study in ``study_dir`` (the folder holding the participant folders, e.g.
    ``data/studies/handover-microgravity``) and write the report into ``out_dir``.

    ``out_dir`` is created when missing and must lie outside ``study_dir``; nothing inside
    ``study_dir`` is written, renamed or locked. Writes ``report.md``, ``report.html`` (images
    embedded), ``questionnaire.png``, ``metrics.png`` and the CSV tables (see
    :mod:`study.analysis.report`). Problems with the data (missing or damaged files, unfinished
    participants, answers without a round) are listed in the report; the rest is analysed.
    """
    settings = settings or AnalysisSettings()
    study_dir, out_dir = Path(study_dir), Path(out_dir)
    data = load_study_data(study_dir)
    if out_dir.resolve().is_relative_to(study_dir.resolve()):
        raise ValueError(f"{out_dir}: the analysis must be written outside the study folder {study_dir}")
    os.makedirs(out_dir, exist_ok=True)

    round_rows, log_problems = _read_logs(data, settings)
    problems = data.problems + log_problems
    if not data.participants:
        problems.append(
            f"{study_dir}: no participant folder with a readable session.json: nothing to analyse"
        )
    a, b = settings.compare
    behaviours = [x for x in (a, b) if x in data.behaviours] + [x for x in data.behaviours if x not in (a, b)]
    if not (a in data.behaviours and b in data.behaviours) and data.participants:
        problems.append(f"the study lacks {a!r} or {b!r}: no paired tests")

    # questionnaire
    q_raw = [
        (r.participant, r.task, r.behaviour, sid, float(v))
        for r in data.rounds
        if r.answers
        for sid, v in r.answers.items()
    ]
    q_means = participant_means(q_raw)
    q_desc = _descriptives(q_raw, q_means, data.tasks, behaviours, data.statements)
    q_tests = paired_tests("questionnaire", q_means, data.tasks, data.statements, settings)

    # objective metrics
    m_raw = [
        (rr.participant, rr.task, rr.behaviour, name, v)
        for rr in round_rows
        for name, v in rr.metrics.values.items()
        if v is not None
    ]
    m_means = participant_means(m_raw)
    names = [m.name for m in METRICS]
    m_desc = _descriptives(m_raw, m_means, data.tasks, behaviours, names)
    m_tests = paired_tests(
        "metrics", m_means, data.tasks, names, settings, settings.metric_family == "metric"
    )

    failures = failure_table(data.rounds, data.tasks, behaviours)

    q_bars = {(r.task, r.behaviour, r.measure): (r.mean, r.sd, r.n_participants) for r in q_desc}
    fig_q = questionnaire_figure(
        q_bars,
        data.tasks,
        data.statements,
        behaviours,
        {(t.task, t.measure): t.p_holm for t in q_tests},
        data.scale,
        data.constructs,
    )
    m_bars = {(r.task, r.behaviour, r.measure): (r.mean, r.sd, r.n_participants) for r in m_desc}
    fig_m = metrics_figure(m_bars, data.tasks, [(m.name, m.label, m.unit) for m in METRICS], behaviours)
    figures = {
        "questionnaire": render(fig_q, "questionnaire", settings.dpi),
        "metrics": render(fig_m, "metrics", settings.dpi),
    }

    n_complete = sum(1 for p in data.participants if data.answered.get(p, 0) >= data.scheduled.get(p, 0) > 0)
    report = AnalysisReport(
        study_dir=study_dir,
        out_dir=out_dir,
        study=data.name,
        participants=list(data.participants),
        n_complete=n_complete,
        tasks=list(data.tasks),
        behaviours=behaviours,
        statements=list(data.statements),
        problems=problems,
        questionnaire=q_desc,
        questionnaire_tests=q_tests,
        failures=failures,
        rounds=round_rows,
        metric_summary=m_desc,
        metric_tests=m_tests,
        figures=figures,
        versions=versions(),
        settings=settings,
    )
    report.files = write_outputs(report, data)
    return report
