"""Paired statistics: a hand-checked example, agreement with scipy, Holm, and the type-I error rate."""

from itertools import product

import numpy as np
import pytest
from scipy import stats

from study.analysis.stats import holm, paired_t, signed_rank
from study.response_model import ResponseModel, simulate_answers

# Per-participant means (two 1-9 answers averaged: a 0.5 grid), one zero difference, tied |d|.
RIGID = np.array([6.5, 7.0, 5.0, 8.0, 6.0, 7.5, 4.5, 6.0])
COMPLIANT = np.array([5.0, 7.0, 4.0, 6.5, 6.5, 5.0, 5.5, 4.0])


def midranks(values: list[float]) -> list[float]:
    """Ranks 1..n of ``values`` with ties given their mean rank, written out by hand."""
    order = sorted(values)
    return [float(np.mean([i + 1 for i, v in enumerate(order) if v == x])) for x in values]


def test_hand_checked_example_statistic_pvalue_and_effect_size() -> None:
    d = list(RIGID - COMPLIANT)  # [1.5, 0, 1, 1.5, -0.5, 2.5, -1, 2]
    nonzero = [x for x in d if x != 0]  # zero_method "wilcox": the zero is dropped
    ranks = midranks([abs(x) for x in nonzero])
    assert ranks == [4.5, 2.5, 4.5, 1.0, 7.0, 2.5, 6.0]
    w_plus = sum(r for r, x in zip(ranks, nonzero, strict=True) if x > 0)
    w_minus = sum(r for r, x in zip(ranks, nonzero, strict=True) if x < 0)
    assert (w_plus, w_minus) == (24.5, 3.5)

    # exact p: every one of the 2^7 sign assignments of the ranks is equally likely under H0
    centre = sum(ranks) / 2
    extreme = 0
    for signs in product((0, 1), repeat=len(ranks)):
        w = sum(r for r, s in zip(ranks, signs, strict=True) if s)
        extreme += abs(w - centre) >= abs(w_plus - centre)
    p_enumerated = extreme / 2 ** len(ranks)
    # by hand: W+ <= 3.5 for {}, {1}, {2.5}, {2.5'}, {1, 2.5}, {1, 2.5'}, and as many >= 24.5
    assert p_enumerated == 12 / 128
    rank_biserial = (w_plus - w_minus) / (w_plus + w_minus)
    assert rank_biserial == 0.75

    r = signed_rank(np.array(d))
    assert float(r.w_plus) == w_plus and float(r.w_minus) == w_minus
    assert float(r.statistic) == min(w_plus, w_minus)
    assert float(r.pvalue) == pytest.approx(p_enumerated, abs=1e-15)
    assert float(r.rank_biserial) == pytest.approx(rank_biserial)
    assert str(r.method) == "permutation" and bool(r.ties) and int(r.n_zero) == 1 and int(r.n) == 8

    t = paired_t(np.array(d))
    ref = stats.ttest_rel(RIGID, COMPLIANT)
    assert float(t.mean_diff) == pytest.approx(7 / 8)
    assert float(t.t) == pytest.approx(ref.statistic) and float(t.pvalue) == pytest.approx(ref.pvalue)
    assert float(t.df) == 7
    half = stats.t.ppf(0.975, 7) * np.std(d, ddof=1) / np.sqrt(8)
    assert (float(t.ci_low), float(t.ci_high)) == pytest.approx((7 / 8 - half, 7 / 8 + half))


def test_agrees_with_scipy_exact_permutation_and_asymptotic() -> None:
    rng = np.random.default_rng(7)
    cases = [(RIGID, COMPLIANT)]
    for n in (6, 9, 10):
        cases.append((np.round(rng.normal(5.5, 1.5, n) * 2) / 2, np.round(rng.normal(5.0, 1.5, n) * 2) / 2))
    for x, y in cases:
        n = x.size
        assert np.any(x == y) or len(set(np.abs(x - y))) < n  # zeros or ties: the permutation path
        for zero_method in ("wilcox", "pratt"):
            ours = signed_rank(x - y, zero_method=zero_method)
            # all 2^n sign flips: what scipy >= 1.15 does by default for n <= 13 with ties/zeros
            perm = stats.wilcoxon(
                x, y, zero_method=zero_method, method=stats.PermutationMethod(n_resamples=2**n)
            )
            assert float(ours.pvalue) == pytest.approx(perm.pvalue, rel=1e-12)
            assert float(ours.statistic) == perm.statistic
            asym = signed_rank(x - y, zero_method=zero_method, method="asymptotic")
            ref = stats.wilcoxon(x, y, zero_method=zero_method, method="asymptotic")
            assert float(asym.pvalue) == pytest.approx(ref.pvalue, rel=1e-12)
            corr = signed_rank(x - y, zero_method=zero_method, method="asymptotic", correction=True)
            ref = stats.wilcoxon(x, y, zero_method=zero_method, method="asymptotic", correction=True)
            assert float(corr.pvalue) == pytest.approx(ref.pvalue, rel=1e-12)
    # continuous data, no ties: scipy's exact distribution
    x, y = rng.normal(size=(2, 11))
    untied = signed_rank(x - y)
    assert float(untied.pvalue) == pytest.approx(stats.wilcoxon(x, y, method="exact").pvalue)
    assert str(untied.method) == "exact"


def test_vectorised_slices_equal_one_at_a_time_and_nan_is_a_missing_pair() -> None:
    rng = np.random.default_rng(3)
    d = np.round(rng.normal(0.5, 1.0, (4, 6, 10)) * 2) / 2
    d[0, 0, 3] = np.nan
    batch = signed_rank(d)
    assert batch.pvalue.shape == (4, 6)
    for i, j in [(0, 0), (1, 2), (3, 5)]:
        row = d[i, j][~np.isnan(d[i, j])]
        one = signed_rank(row)
        assert float(one.pvalue) == batch.pvalue[i, j] and float(one.w_plus) == batch.w_plus[i, j]
    assert batch.n[0, 0] == 9 and batch.n[1, 1] == 10
    allzero = signed_rank(np.zeros(6))
    assert float(allzero.pvalue) == 1.0 and str(allzero.method) == "none"


def test_holm_step_down() -> None:
    p = np.array([0.01, 0.04, 0.03, np.nan, 0.2])
    # sorted 0.01, 0.03, 0.04, 0.2 with m = 4: 0.04, 0.09, max(0.09, 0.08), 0.2
    assert holm(p)[[0, 2, 1, 4]] == pytest.approx([0.04, 0.09, 0.09, 0.2])
    assert np.isnan(holm(p)[3])
    assert holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])


def _study_tests(answers: np.ndarray) -> np.ndarray:
    """p-values (studies, tasks, statements) of rigid vs compliant on per-participant means."""
    means = answers.mean(axis=4)  # (S, P, T, B, Q): repetitions averaged
    d = means[:, :, :, 0, :] - means[:, :, :, 1, :]  # rigid - compliant, (S, P, T, Q)
    return np.moveaxis(d, 1, -1)  # participants last


def test_rejection_rate_under_the_null_stays_near_five_percent() -> None:
    rng = np.random.default_rng(20240611)
    answers = simulate_answers(ResponseModel(effect=0.0), rng, n_studies=400, n_participants=10)
    d = _study_tests(answers)
    w = signed_rank(d)
    t = paired_t(d)
    n_tests = w.pvalue.size  # 400 studies x 9 independent tests
    rate = float(np.mean(w.pvalue < 0.05))
    # The exact test with ties is discrete and conservative; above 5 % only by binomial noise (3 SD).
    assert 0.01 <= rate <= 0.08
    assert rate <= 0.05 + 3 * np.sqrt(0.05 * 0.95 / n_tests)
    assert 0.03 <= float(np.mean(t.pvalue < 0.05)) <= 0.07
    # and a built-in effect is found: 1.5 scale points at N = 10
    strong = _study_tests(simulate_answers(ResponseModel(effect=1.5), rng, n_studies=100, n_participants=10))
    assert float(np.mean(signed_rank(strong).pvalue < 0.05)) > 0.9
