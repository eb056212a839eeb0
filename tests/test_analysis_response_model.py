"""The virtual participants' response model: its terms, the scale, determinism, the vectorised twin."""

import numpy as np
import pytest

from study.response_model import ResponseModel, VirtualParticipant, simulate_answers

FAILED = {"success": False, "reason": "timeout", "failed_attempts": 1}
OK = {"success": True, "reason": "delivered", "failed_attempts": 0}


def test_latent_score_is_the_stated_sum_of_terms() -> None:
    m = ResponseModel(
        effect={("h2r", "S1"): 2.0, "collab": 1.0},
        baseline={"S1": 6.0, "S2": 5.0, "S3": 7.0},
        failure_penalty={"S1": 1.5},
        failed_attempt_penalty={"S1": 0.5, "S2": 0.25},
    )
    who = VirtualParticipant(tendency=0.5)
    rigid = m.latent(who, "h2r", "rigid", OK)
    compliant = m.latent(who, "h2r", "compliant", OK)
    assert rigid["S1"] - compliant["S1"] == pytest.approx(2.0)  # the effect is rigid - compliant
    assert rigid["S2"] == compliant["S2"] == 5.5  # no effect for (h2r, S2)
    assert m.effect_for("collab", "S3") == 1.0 and m.effect_for("r2h", "S1") == 0.0
    failed = m.latent(who, "h2r", "rigid", FAILED)
    assert rigid["S1"] - failed["S1"] == pytest.approx(1.5 + 0.5)  # failure, plus one failed attempt
    assert rigid["S2"] - failed["S2"] == pytest.approx(0.25)
    assert rigid["S3"] == failed["S3"]
    with pytest.raises(ValueError, match="behaviour"):
        m.latent(who, "h2r", "floppy", OK)


def test_answers_are_rounded_half_up_and_clipped_to_the_scale() -> None:
    m = ResponseModel()
    assert m.to_answer(np.array([-3.0, 0.6, 4.5, 5.49, 8.5, 12.0])).tolist() == [1, 1, 5, 5, 9, 9]
    rng = np.random.default_rng(0)
    loud = ResponseModel(effect=20.0, noise_sd=5.0)
    who = loud.participant(rng, ["r2h"])
    values = [v for _ in range(200) for v in loud.answer(rng, who, "r2h", "compliant").values()]
    assert set(values) <= set(range(1, 10)) and min(values) == 1


def test_same_generator_state_same_answers() -> None:
    m = ResponseModel(effect=1.0, effect_sd=0.5)

    def draw(seed: int) -> list[dict[str, int]]:
        rng = np.random.default_rng(seed)
        who = m.participant(rng, ["r2h", "h2r"])
        return [m.answer(rng, who, t, b, OK) for t in ("r2h", "h2r") for b in ("rigid", "compliant")]

    assert draw(5) == draw(5)
    assert draw(5) != draw(6)


def test_vectorised_simulation_has_the_scalar_models_means() -> None:
    m = ResponseModel(effect={"h2r": 2.0}, participant_sd=1.0, noise_sd=1.0)
    rng = np.random.default_rng(11)
    a = simulate_answers(m, rng, n_studies=200, n_participants=10)
    assert a.shape == (200, 10, 3, 2, 2, 3) and a.dtype == np.int64
    diff = a[:, :, :, 0].mean(axis=(0, 1, 3)) - a[:, :, :, 1].mean(axis=(0, 1, 3))  # (task, statement)
    assert diff[1] == pytest.approx([2.0, 2.0, 2.0], abs=0.15)  # h2r: the effect, barely shrunk by clipping
    assert diff[0] == pytest.approx([0, 0, 0], abs=0.1) and diff[2] == pytest.approx([0, 0, 0], abs=0.1)
    # the scalar path, same model: same mean answer for h2r rigid S1
    scalar = []
    for _ in range(2000):
        who = m.participant(rng, ["h2r"])
        scalar.append(m.answer(rng, who, "h2r", "rigid")["S1"])
    assert np.mean(scalar) == pytest.approx(a[:, :, 1, 0, :, 0].mean(), abs=0.1)
    failed = simulate_answers(m, rng, 100, 10, failed=np.ones((1, 1, 3, 2, 2), bool))
    assert a[..., 0].mean() - failed[..., 0].mean() == pytest.approx(1.5, abs=0.15)  # the S1 penalty


def test_analysis_and_response_model_import_neither_app_nor_simulation_nor_ui() -> None:
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "import sys, study.analysis, study.analysis.synthetic, study.response_model\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in {'app', 'mujoco', 'viser', 'pinocchio'})\n"
        "print(','.join(bad))"
    )
    repo = Path(__file__).resolve().parent.parent
    out = subprocess.run([sys.executable, "-c", code], cwd=repo, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
