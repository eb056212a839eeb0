"""End to end: a simulated study with a strong built-in effect, analysed into figures, tables and reports."""

import hashlib
import json
from collections import Counter
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
import scipy
from scipy import stats

from study.analysis import AnalysisReport, analyze, questionnaire_figure
from study.analysis.synthetic import build_study
from study.response_model import ResponseModel

# rigid much better in r2h and h2r, much worse in collab: the direction must come out per task
EFFECT = {"r2h": 3.0, "h2r": 3.0, "collab": -3.0}
WITH_MCAP = ("P01", "P02")


def digest(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def study(
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[Path, AnalysisReport, dict[str, str], dict[str, str]]:
    root = tmp_path_factory.mktemp("studies")
    model = ResponseModel(effect=EFFECT, baseline=5.0)
    study_dir = build_study(
        root, np.random.default_rng(2024), 10, model=model, mcap=lambda pid, k: pid in WITH_MCAP, rate_hz=20.0
    )
    before = digest(study_dir)
    report = analyze(study_dir, root / "out")
    return study_dir, report, before, digest(study_dir)


def test_the_built_in_effect_is_found_in_the_right_direction(study: tuple) -> None:
    _, report, _, _ = study
    assert report.n_participants == 10 and report.n_complete == 10
    assert len(report.questionnaire_tests) == 9
    for t in report.questionnaire_tests:
        sign = np.sign(EFFECT[t.task])
        assert t.n_pairs == 10
        assert t.p_wilcoxon < 0.01, t
        assert t.p_holm < 0.05 and t.p_t < 0.01
        assert (
            np.sign(t.mean_diff) == sign and np.sign(t.rank_biserial) == sign and abs(t.rank_biserial) > 0.8
        )
        assert t.method in ("exact", "permutation") and t.zero_method == "wilcox"
    # the objective metrics of the synthetic rounds: rigid pulls harder with a smaller gripper error
    assert all(report.test(task, "peak_force_n", "metrics").p_wilcoxon < 0.01 for task in report.tasks)
    assert all(report.test(task, "gripper_error_rms_m", "metrics").mean_diff < 0 for task in report.tasks)


def test_statistics_equal_scipy_on_means_read_straight_from_the_answer_files(study: tuple) -> None:
    study_dir, report, _, _ = study
    values: dict[tuple[str, str, str], list[int]] = {}
    for f in sorted(study_dir.glob("*/answers.jsonl")):
        for line in f.read_text().splitlines():
            a = json.loads(line)
            for sid, v in a["answers"].items():
                values.setdefault((f.parent.name, a["task"], a["behaviour"], sid), []).append(v)
    pids = sorted({k[0] for k in values})
    for task, sid in (("h2r", "S1"), ("collab", "S3")):
        rigid = np.array([np.mean(values[(p, task, "rigid", sid)]) for p in pids])
        compliant = np.array([np.mean(values[(p, task, "compliant", sid)]) for p in pids])
        t = report.test(task, sid)
        ref = stats.wilcoxon(rigid, compliant, method=stats.PermutationMethod(n_resamples=2**10))
        assert t.p_wilcoxon == pytest.approx(ref.pvalue, rel=1e-12) and t.statistic == ref.statistic
        assert t.p_t == pytest.approx(stats.ttest_rel(rigid, compliant).pvalue)
        row = next(
            r for r in report.questionnaire if (r.task, r.behaviour, r.measure) == (task, "rigid", sid)
        )
        assert row.mean == pytest.approx(rigid.mean()) and row.sd == pytest.approx(rigid.std(ddof=1))


def test_failure_table_equals_the_logged_outcomes_cell_by_cell(study: tuple) -> None:
    study_dir, report, _, _ = study
    failed_rounds: Counter[tuple[str, str]] = Counter()
    failed_attempts: Counter[tuple[str, str]] = Counter()
    rounds: Counter[tuple[str, str]] = Counter()
    for f in sorted(study_dir.glob("*/session.json")):
        session = json.loads(f.read_text())
        for scheduled, entry in zip(session["schedule"]["rounds"], session["rounds"], strict=True):
            outcome = entry["attempts"][-1]["outcome"]
            cell = (scheduled["task"], scheduled["behaviour"])
            rounds[cell] += 1
            failed_rounds[cell] += not outcome["success"]
            failed_attempts[cell] += outcome["failed_attempts"]
    assert sum(failed_rounds.values()) > 0  # the synthetic study has failures to count
    for row in report.failures:
        cell = (row.task, row.behaviour)
        assert (row.rounds, row.failed_rounds, row.failed_attempts) == (
            rounds[cell],
            failed_rounds[cell],
            failed_attempts[cell],
        )
        assert sum(row.reasons.values()) == row.failed_rounds
    csv_rows = (report.out_dir / "failures.csv").read_text().splitlines()
    assert len(csv_rows) == 1 + 6


def test_mcap_rounds_feed_the_objective_and_fluency_metrics(study: tuple) -> None:
    _, report, _, _ = study
    for rr in report.rounds:
        if rr.participant in WITH_MCAP:
            assert rr.mcap == "complete"
            assert rr.metrics.sources["peak_force_n"] == "mcap"
            assert rr.metrics.values["human_idle_pct"] is not None
            assert rr.metrics.values["peak_force_n"] == pytest.approx(
                rr.metrics.outcome_values["peak_force_n"]
            )
        else:
            assert rr.mcap == "missing" and rr.metrics.sources["peak_force_n"] == "outcome"
            assert rr.metrics.values["human_idle_pct"] is None
    fluency = report.test("r2h", "robot_idle_pct", "metrics")
    assert fluency.n_pairs == len(WITH_MCAP)


def test_files_figures_and_report_contents(study: tuple) -> None:
    _, report, _, _ = study
    for name in (
        "report.md",
        "report.html",
        "questionnaire.png",
        "metrics.png",
        "questionnaire_summary.csv",
        "questionnaire_summary.md",
        "questionnaire_tests.csv",
        "failures.csv",
        "rounds.csv",
        "metrics_summary.csv",
        "metrics_tests.csv",
    ):
        assert report.files[name].stat().st_size > 0, name
    info = report.figures["questionnaire"]
    assert info.grid == (3, 3) and info.n_axes == 9
    image = matplotlib.image.imread(report.files["questionnaire.png"])
    assert image.shape[:2] == (info.size_px[1], info.size_px[0]) and min(info.size_px) > 300

    bars = {(r.task, r.behaviour, r.measure): (r.mean, r.sd, r.n_participants) for r in report.questionnaire}
    fig = questionnaire_figure(bars, report.tasks, report.statements, report.behaviours)
    assert len(fig.axes) == 9
    assert {ax.get_subplotspec().get_geometry()[:2] for ax in fig.axes} == {(3, 3)}
    assert [len(ax.patches) for ax in fig.axes] == [2] * 9  # rigid and compliant bars in every panel

    html = report.files["report.html"].read_text()
    assert html.count("data:image/png;base64,") == 2 and 'src="http' not in html and "<link" not in html
    md = report.files["report.md"].read_text()
    for text in (
        "Wilcoxon signed-rank",
        "zero_method 'wilcox'",
        "exact",
        "Holm",
        f"SciPy {scipy.__version__}",
        "N = 10 participant(s)",
        "rank-biserial",
        "paired t-test",
        "(Table 1)",
        "Functional delay",
    ):
        assert text in md and text in html.replace("&#x27;", "'"), text
    assert len((report.out_dir / "questionnaire_summary.csv").read_text().splitlines()) == 1 + 3 * 2 * 3


def test_the_study_folder_is_not_modified(study: tuple) -> None:
    study_dir, report, before, after = study
    assert before == after
    assert not any(p.is_relative_to(study_dir) for p in report.files.values())
    with pytest.raises(ValueError, match="outside the study folder"):
        analyze(study_dir, study_dir / "analysis")
    assert digest(study_dir) == before
