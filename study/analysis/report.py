"""Write the analysis: CSV tables, PNG figures, ``report.md`` and a self-contained ``report.html``.

Files in the output folder (each written to a temporary name, then renamed):

- ``questionnaire_summary.csv`` / ``.md``: mean and SD per task x behaviour x statement;
- ``questionnaire_tests.csv``: rigid vs compliant per task and statement (Wilcoxon, t, Holm);
- ``failures.csv``: Table 1, failed handovers per task x behaviour;
- ``rounds.csv``: every run round with its outcome and objective metrics (value and source);
- ``metrics_summary.csv``, ``metrics_tests.csv``: the same summaries and tests for the metrics;
- ``questionnaire.png`` (the tasks x statements grid), ``metrics.png``;
- ``report.md`` (figures linked) and ``report.html`` (figures embedded as base64 PNG).

The two reports are rendered from one list of blocks (heading, paragraph, list, table, figure),
so they say the same thing.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import math
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from study.analysis.figures import TASK_LABELS, p_label
from study.analysis.load import StudyData
from study.analysis.metrics import METRICS, MetricDef

if TYPE_CHECKING:  # core imports this module to write its report
    from study.analysis.core import AnalysisReport, DescriptiveRow, PairedTestRow

# -- a small document model ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Heading:
    text: str
    level: int = 2


@dataclass(frozen=True)
class Para:
    text: str


@dataclass(frozen=True)
class Bullets:
    items: list[str]


@dataclass(frozen=True)
class Table:
    header: list[str]
    rows: list[list[str]]
    caption: str = ""


@dataclass(frozen=True)
class Image:
    file: str
    png: bytes
    caption: str


Block = Heading | Para | Bullets | Table | Image


def _md(blocks: Sequence[Block]) -> str:
    out: list[str] = []
    for b in blocks:
        if isinstance(b, Heading):
            out.append("#" * b.level + " " + b.text)
        elif isinstance(b, Para):
            out.append(b.text)
        elif isinstance(b, Bullets):
            out.append("\n".join(f"- {item}" for item in b.items) if b.items else "- none")
        elif isinstance(b, Table):
            lines = []
            if b.caption:
                lines += [f"*{b.caption}*", ""]
            lines.append("| " + " | ".join(b.header) + " |")
            lines.append("|" + "|".join("---" for _ in b.header) + "|")
            lines += ["| " + " | ".join(c.replace("|", "\\|") for c in row) + " |" for row in b.rows]
            out.append("\n".join(lines))
        else:
            out.append(f"![{b.caption}]({b.file})\n\n*{b.caption}*")
    return "\n\n".join(out) + "\n"


_CSS = """
body { font-family: -apple-system, 'Segoe UI', Helvetica, Arial, sans-serif; max-width: 1100px;
       margin: 2em auto; padding: 0 1em; color: #222; line-height: 1.45; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; font-size: 0.88em; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.55em; text-align: right; }
th { background: #eef1f5; } td:first-child, th:first-child { text-align: left; }
caption { caption-side: top; text-align: left; font-style: italic; padding-bottom: 0.3em; }
figure { margin: 1em 0 2em; } figure img { max-width: 100%; } figcaption { font-style: italic; }
li { margin: 0.15em 0; }
"""


def _html(title: str, blocks: Sequence[Block]) -> str:
    esc = html.escape
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{esc(title)}</title><style>{_CSS}</style></head><body>",
    ]
    for b in blocks:
        if isinstance(b, Heading):
            parts.append(f"<h{b.level}>{esc(b.text)}</h{b.level}>")
        elif isinstance(b, Para):
            parts.append(f"<p>{esc(b.text)}</p>")
        elif isinstance(b, Bullets):
            items = b.items or ["none"]
            parts.append("<ul>" + "".join(f"<li>{esc(i)}</li>" for i in items) + "</ul>")
        elif isinstance(b, Table):
            cap = f"<caption>{esc(b.caption)}</caption>" if b.caption else ""
            head = "".join(f"<th>{esc(h)}</th>" for h in b.header)
            body = "".join("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in row) + "</tr>" for row in b.rows)
            parts.append(f"<table>{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
        else:
            data = base64.b64encode(b.png).decode("ascii")
            parts.append(
                f'<figure><img alt="{esc(b.caption)}" src="data:image/png;base64,{data}">'
                f"<figcaption>{esc(b.caption)}</figcaption></figure>"
            )
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


# -- formatting -------------------------------------------------------------------------------------


def _f(x: float | None, digits: int = 2) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{x:.{digits}f}"


def _g(x: float | None) -> str:
    """Adaptive precision for metric values of any magnitude."""
    if x is None or not math.isfinite(x):
        return "n/a"
    return f"{x:.3g}" if abs(x) < 0.1 and x != 0 else f"{x:.2f}"


def _csv_value(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if not math.isfinite(v) else repr(v)
    if isinstance(v, dict):
        return "; ".join(f"{k}: {n}" for k, n in v.items())
    return v


def _write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def _write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows([[_csv_value(v) for v in row] for row in rows])
    _write_bytes(path, buf.getvalue().encode("utf-8"))


def _metric(name: str) -> MetricDef:
    return next(m for m in METRICS if m.name == name)


# -- tables -------------------------------------------------------------------------------------------


def _desc_table(
    rows: Sequence[DescriptiveRow],
    behaviours: Sequence[str],
    measures: Sequence[str],
    label: dict[str, str],
    fmt: Any = _f,
) -> Table:
    header = ["Task", "Measure"] + [f"{b.capitalize()} mean (SD)" for b in behaviours] + ["N"]
    by = {(r.task, r.behaviour, r.measure): r for r in rows}
    tasks = list(dict.fromkeys(r.task for r in rows))
    body = []
    for t in tasks:
        for m in measures:
            cells = [TASK_LABELS.get(t, t), label.get(m, m)]
            ns = []
            for b in behaviours:
                r = by.get((t, b, m))
                cells.append("n/a" if r is None else f"{fmt(r.mean)} ({fmt(r.sd)})")
                ns.append(str(r.n_participants) if r else "0")
            cells.append("/".join(ns))
            body.append(cells)
    return Table(header, body)


def _tests_table(
    rows: Sequence[PairedTestRow], a: str, b: str, label: dict[str, str], fmt: Any = _f
) -> Table:
    header = [
        "Task",
        "Measure",
        "N",
        f"{a.capitalize()} M",
        f"{b.capitalize()} M",
        "Diff M [95% CI]",
        "W+ / W-",
        "p (Wilcoxon)",
        "method",
        "zeros",
        "r (rank-biserial)",
        "t (df)",
        "p (t)",
        "p Holm (Wilcoxon)",
        "p Holm (t)",
    ]
    body = [
        [
            TASK_LABELS.get(r.task, r.task),
            label.get(r.measure, r.measure),
            str(r.n_pairs),
            fmt(r.mean_a),
            fmt(r.mean_b),
            f"{fmt(r.mean_diff)} [{fmt(r.ci_low)}, {fmt(r.ci_high)}]",
            f"{r.w_plus:g} / {r.w_minus:g}",
            p_label(r.p_wilcoxon),
            r.method + (", ties" if r.ties else ""),
            str(r.n_zero),
            _f(r.rank_biserial),
            f"{_f(r.t)} ({r.df:g})",
            p_label(r.p_t),
            p_label(r.p_holm),
            p_label(r.p_t_holm),
        ]
        for r in rows
    ]
    return Table(header, body)


_TEST_FIELDS = [
    "family",
    "task",
    "measure",
    "n_pairs",
    "mean_a",
    "mean_b",
    "mean_diff",
    "median_diff",
    "w_plus",
    "w_minus",
    "statistic",
    "p_wilcoxon",
    "method",
    "zero_method",
    "n_zero",
    "ties",
    "rank_biserial",
    "t",
    "df",
    "p_t",
    "ci_low",
    "ci_high",
    "dz",
    "p_holm",
    "p_t_holm",
    "holm_family",
]


def _methods_text(report: AnalysisReport, data: StudyData) -> list[str]:
    s = report.settings
    a, b = s.compare
    v = report.versions
    n = report.n_participants
    n_q = len(report.questionnaire_tests)
    n_m = len(report.metric_tests)
    methods = sorted({r.method for r in report.questionnaire_tests + report.metric_tests})
    lo, hi = data.scale
    unfinished = n - report.n_complete
    pairs = sorted({r.n_pairs for r in report.questionnaire_tests})
    pair_text = (
        (
            f"N = {pairs[0]} pairs per test"
            if len(pairs) == 1
            else f"N = {pairs[0]} to {pairs[-1]} pairs per test"
        )
        if pairs
        else "no complete pairs"
    )
    zero_text = (
        "zero differences were dropped before ranking (Wilcoxon's zero_method 'wilcox'), so n is the "
        "number of non-zero differences"
        if s.zero_method == "wilcox"
        else "zero differences were ranked with the others and then left out of both rank sums "
        "(Pratt's zero_method)"
    )
    exact_text = (
        "P-values are exact: the null distribution of W+ conditional on the observed ranks (midranks for "
        "tied |d|) was counted over all 2^n equally likely sign assignments. Without ties or zeros this is "
        "the classic exact test (scipy.stats.wilcoxon(method='exact')); with them it is the permutation "
        "test that scipy.stats.wilcoxon(method='auto') performs for n <= 13 since SciPy 1.15, and "
        f"the implementation is checked against SciPy {v['scipy']} in the test suite. The two-sided "
        "p-value is min(1, 2 min(P(W+ <= w), P(W+ >= w)))."
    )
    if "asymptotic" in methods:
        exact_text += (
            " Tests with more than 50 pairs used the normal approximation with the tie correction of "
            "the variance and no continuity correction."
        )
    if s.wilcoxon_method == "asymptotic":
        exact_text = (
            "P-values use the normal approximation of W+ with the tie correction of the variance and no "
            "continuity correction (method forced to 'asymptotic')."
        )
    participants = (
        f"N = {n} participant(s) were analysed"
        + (
            f" ({report.n_complete} completed every round, {unfinished} unfinished: their answered rounds "
            "are included)"
            if unfinished
            else " (all completed every round)"
        )
        + f". After each round they rated {len(data.statements)} statements ({', '.join(data.statements)}) "
        f"on a {lo}-{hi} scale; the design had {len(data.tasks)} tasks x {len(data.behaviours)} behaviours x "
        f"{data.repetitions or '?'} repetitions."
    )
    n_min = min((r.n_pairs - r.n_zero for r in report.questionnaire_tests), default=0)
    p_min = 2.0 ** (1 - n_min)
    floor_text = (
        f" With n = {n_min} non-zero differences (the fewest in any questionnaire test) the smallest "
        f"attainable exact two-sided p-value is 2 / 2^n = {p_min:.4f}, so a Holm family of m such tests can "
        f"reach alpha only where m x {p_min:.4f} < alpha."
        if 0 < n_min <= 50 and s.wilcoxon_method != "asymptotic"
        else ""
    )
    stats_text = (
        "For each participant, task, behaviour and statement the answers of the repetitions were averaged "
        f"(the mean of the repetitions answered). {a.capitalize()} and {b.capitalize()} were compared on "
        f"these paired per-participant means, d = {a} - {b}, for each task and statement ({n_q} tests, "
        f"{pair_text}; a participant lacking either behaviour of a task is left out of that test), with the "
        f"two-sided Wilcoxon signed-rank test; {zero_text}. {exact_text} Averaging two answers on the "
        f"{lo}-{hi} scale gives values on a 0.5 grid, so ties and zero differences are frequent; the exact "
        "conditional test is then discrete and conservative. Effect size: the matched-pairs rank-biserial "
        f"correlation r = (W+ - W-) / (W+ + W-), positive when {a} is rated higher. A paired t-test "
        "(df = N - 1) with the mean difference, its 95 % confidence interval and Cohen's d_z is reported "
        "beside it. P-values were adjusted with the Holm-Bonferroni procedure within the family of the "
        f"{n_q} questionnaire tests; the objective metrics (the same tests on per-participant means of the "
        f"per-round metrics, {n_m} tests) were adjusted "
        + (
            "within each metric across the tasks"
            if s.metric_family == "metric"
            else f"as one family of {n_m}"
        )
        + f". alpha = {s.alpha} applies to the adjusted p-values."
        + floor_text
    )
    failures = (
        "Failed handovers (Table 1) are counted from the outcome recorded for each run round (the answered "
        "attempt, or the latest attempt with an outcome): 'failed rounds' are rounds whose outcome was not "
        "a success; 'failed attempts' is the sum of the outcomes' failed_attempts, the failed transfer "
        "attempts within a round (retries included, as the simulation counts them). Interrupted attempts "
        "without an outcome are not counted."
    )
    software = (
        f"Computed with Python {v['python']}, NumPy {v['numpy']}, SciPy {v['scipy']} (paired t and normal "
        f"distributions, ranks), matplotlib {v['matplotlib']} and mcap {v['mcap']} (zerog-handover "
        f"{v['zerog-handover']}). Wilcoxon p-values by method (exact: no ties or zeros; permutation: all "
        f"sign flips with ties or zeros; none: no non-zero difference): questionnaire "
        f"{_method_counts(report.questionnaire_tests)}; metrics {_method_counts(report.metric_tests)}."
    )
    return [participants, stats_text, failures, software]


def _method_counts(rows: Sequence[PairedTestRow]) -> str:
    counts: dict[str, int] = {}
    for r in rows:
        counts[r.method] = counts.get(r.method, 0) + 1
    return ", ".join(f"{k} {n}" for k, n in sorted(counts.items())) or "no tests"


def _metric_definitions(report: AnalysisReport) -> list[str]:
    ms = report.settings.metrics
    return [
        "Round duration: t = 0 to the first entry into a terminal FSM state (done, failed). Transfer phase: "
        "time spent in the FSM's transfer-phase states.",
        "Signal to release: from the robot's first ready signal (first entry into state "
        f"'{ms.signal_state}') to the first /object sample of the final run in which the task's final "
        "receiver (human for r2h and collab, robot for h2r) holds the bar alone; missing when the round "
        "ends otherwise. Without /object data: the outcome's release_t - signal_t.",
        "Peak interaction force: max |f_ext[0:3]| (N) over /controller samples in the transfer phase with "
        "the impedance controller on. Gripper error: the RMS of |x_tilde[0:3]| (m) over the same samples.",
        "Hoffman's fluency metrics (percent of the round duration). Human active: palm speed "
        f"|p(t + w/2) - p(t - w/2)| / w > {ms.hand_speed_threshold_mps:g} m/s, "
        f"w = {ms.hand_speed_window_s:g} s, "
        f"over tracked /hand samples (gaps over {ms.hand_max_gap_s:g} s and untracked samples are idle). "
        "Robot active: the FSM is in a state in which the robot moves or acts ("
        + ", ".join(sorted(ms.robot_active_states))
        + "); waiting and terminal states are idle. R-IDLE / H-IDLE: time the robot / human is idle; "
        "C-ACT: both active; F-DEL: both idle between the end of one agent's activity and the start of "
        "the other agent's next activity.",
        "Every metric comes from the round's MCAP log where it is readable up to the round's end, else from "
        "the simulation's outcome (rounds.csv names the source of each value); Hoffman's metrics need the "
        "logged hand motion and are missing otherwise.",
    ]


def _blocks(report: AnalysisReport, data: StudyData) -> list[Block]:
    a, b = report.settings.compare
    q_label = {
        s: f"{s} ({data.constructs.get(s, '')})" if data.constructs.get(s) else s for s in data.statements
    }
    m_label = {m.name: f"{m.label} ({m.unit})" for m in METRICS}
    n_rounds = len(report.rounds)
    n_answered = sum(data.answered.values())
    fail_rows = []
    for t in report.tasks:
        cells = [TASK_LABELS.get(t, t)]
        for beh in report.behaviours:
            r = report.failure(t, beh)
            cells.append(f"{r.failed_rounds} / {r.failed_attempts} (of {r.rounds})")
        fail_rows.append(cells)
    reasons = [
        f"{TASK_LABELS.get(r.task, r.task)}, {r.behaviour}: "
        + ", ".join(f"{k} x{v}" for k, v in r.reasons.items())
        for r in report.failures
        if r.reasons
    ]
    sources: dict[str, dict[str, int]] = {}
    for rr in report.rounds:
        for name, src in rr.metrics.sources.items():
            sources.setdefault(name, {}).setdefault(src or "missing", 0)
            sources[name][src or "missing"] += 1
    mcap_states: dict[str, int] = {}
    for rr in report.rounds:
        mcap_states[rr.mcap] = mcap_states.get(rr.mcap, 0) + 1

    blocks: list[Block] = [
        Heading(f"Analysis of study {report.study}", 1),
        Para(
            f"{report.n_participants} participant(s), {report.n_complete} complete; {n_rounds} run round(s), "
            f"{n_answered} answered. Round files: "
            + (", ".join(f"{k} {v}" for k, v in sorted(mcap_states.items())) or "none")
            + f". Comparison: {a} vs {b} (d = {a} - {b})."
        ),
        Heading("Data problems"),
        Para("What is missing or damaged in the study folder; everything else is analysed."),
        Bullets(list(report.problems)),
        Heading("Questionnaire"),
        Image(
            "questionnaire.png",
            report.figures["questionnaire"].png,
            "Mean and SD of the per-participant mean answers, rows = tasks, columns = statements; "
            "p: Wilcoxon signed-rank, Holm-adjusted over the questionnaire family.",
        ),
        _with_caption(
            _desc_table(report.questionnaire, report.behaviours, data.statements, q_label),
            "Mean (SD) of the per-participant means; N participants per behaviour.",
        ),
        _with_caption(
            _tests_table(report.questionnaire_tests, a, b, q_label),
            f"Paired tests {a} vs {b} per task and statement (family of {len(report.questionnaire_tests)}).",
        ),
        Heading("Failed handovers (Table 1)"),
        Table(
            ["Task"] + [f"{beh.capitalize()}: failed rounds / failed attempts" for beh in report.behaviours],
            fail_rows,
            "Failed rounds / sum of failed transfer attempts, out of the run rounds of each condition.",
        ),
        Para("Failure reasons: " + ("; ".join(reasons) if reasons else "none") + "."),
        Heading("Objective metrics"),
        Image(
            "metrics.png",
            report.figures["metrics"].png,
            "Objective metrics per task and behaviour: mean and SD of the per-participant means.",
        ),
        _with_caption(
            _desc_table(report.metric_summary, report.behaviours, [m.name for m in METRICS], m_label, _g),
            "Mean (SD) of the per-participant means of each round metric.",
        ),
        _with_caption(
            _tests_table(report.metric_tests, a, b, m_label, _g),
            f"Paired tests {a} vs {b} per task and metric (family of {len(report.metric_tests)}).",
        ),
        Para(
            "Sources of the round values: "
            + "; ".join(
                f"{_metric(k).label}: " + ", ".join(f"{s} {n}" for s, n in sorted(v.items()))
                for k, v in sources.items()
            )
            + "."
        ),
        Heading("Metric definitions"),
        Bullets(_metric_definitions(report)),
        Heading("Methods"),
        *[Para(p) for p in _methods_text(report, data)],
    ]
    return blocks


def _with_caption(t: Table, caption: str) -> Table:
    return Table(t.header, t.rows, caption)


# -- the files -------------------------------------------------------------------------------------------


def write_outputs(report: AnalysisReport, data: StudyData) -> dict[str, Path]:
    """Write every output file of ``report`` into ``report.out_dir``; returns name -> path."""
    out = report.out_dir
    files: dict[str, Path] = {}

    def put(name: str) -> Path:
        files[name] = out / name
        return files[name]

    desc_header = [
        "task",
        "behaviour",
        "statement",
        "n_participants",
        "mean",
        "sd",
        "n_answers",
        "mean_answers",
        "sd_answers",
    ]
    _write_csv(
        put("questionnaire_summary.csv"),
        desc_header,
        [list(asdict(r).values()) for r in report.questionnaire],
    )
    q_label = {s: s for s in data.statements}
    _write_bytes(
        put("questionnaire_summary.md"),
        _md([_desc_table(report.questionnaire, report.behaviours, data.statements, q_label)]).encode("utf-8"),
    )
    _write_csv(
        put("questionnaire_tests.csv"),
        _TEST_FIELDS,
        [[getattr(r, k) for k in _TEST_FIELDS] for r in report.questionnaire_tests],
    )
    _write_csv(
        put("failures.csv"),
        ["task", "behaviour", "rounds", "failed_rounds", "failed_attempts", "reasons"],
        [
            [r.task, r.behaviour, r.rounds, r.failed_rounds, r.failed_attempts, r.reasons]
            for r in report.failures
        ],
    )
    names = [m.name for m in METRICS]
    _write_csv(
        put("rounds.csv"),
        [
            "participant",
            "round_index",
            "task",
            "behaviour",
            "repetition",
            "attempt",
            "success",
            "reason",
            "failed_attempts",
            "mcap",
        ]
        + names
        + [f"{n}_source" for n in names]
        + [f"outcome_{n}" for n in names]
        + ["notes"],
        [
            [
                rr.participant,
                rr.round_index,
                rr.task,
                rr.behaviour,
                rr.repetition,
                rr.attempt,
                rr.success,
                rr.reason,
                rr.failed_attempts,
                rr.mcap,
            ]
            + [rr.metrics.values[n] for n in names]
            + [rr.metrics.sources[n] for n in names]
            + [rr.metrics.outcome_values[n] for n in names]
            + ["; ".join(rr.metrics.notes)]
            for rr in report.rounds
        ],
    )
    _write_csv(
        put("metrics_summary.csv"),
        [
            "task",
            "behaviour",
            "metric",
            "n_participants",
            "mean",
            "sd",
            "n_rounds",
            "mean_rounds",
            "sd_rounds",
        ],
        [list(asdict(r).values()) for r in report.metric_summary],
    )
    _write_csv(
        put("metrics_tests.csv"),
        _TEST_FIELDS,
        [[getattr(r, k) for k in _TEST_FIELDS] for r in report.metric_tests],
    )
    for name, fig in report.figures.items():
        _write_bytes(put(f"{name}.png"), fig.png)
    blocks = _blocks(report, data)
    _write_bytes(put("report.md"), _md(blocks).encode("utf-8"))
    _write_bytes(put("report.html"), _html(f"Analysis of {report.study}", blocks).encode("utf-8"))
    return files
