"""The paper's impedance validation (Fig. 3), run for real in MuJoCo: both behaviours, both modes."""

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from app.control.validation import ValidationConfig, run_validation

# force from 0.5 s to 2.5 s, then 4.5 s for the compliant behaviour to settle (it needs ~3.4 s)
TIMES = {"t_on_s": 0.5, "t_off_s": 2.5, "duration_s": 7.0}


@pytest.fixture(scope="module")
def results() -> dict[tuple[str, str], object]:
    out = {}
    for mode in ("paper", "whole-body"):
        for behavior in ("rigid", "compliant"):
            out[(behavior, mode)] = run_validation(ValidationConfig(behavior=behavior, mode=mode, **TIMES))
    return out


@pytest.mark.parametrize("mode", ["paper", "whole-body"])
@pytest.mark.parametrize("behavior", ["rigid", "compliant"])
def test_model_prediction_overlaps_the_simulation(results, behavior: str, mode: str) -> None:
    r = results[(behavior, mode)]
    m = r.metrics
    assert m["forced_rel_rms"] <= 0.05
    # the force really moved the gripper: K_D^-1 f at steady state, from the simulation
    k = r.gains.stiffness[0, 0]
    assert m["forced_peak"] > 0.8 * 5.0 / k
    # after the force is removed the error returns below 1 mm and 0.5 deg
    assert m["final_pos_err_m"] < 1e-3
    assert m["final_rot_err_deg"] < 0.5
    assert m["mujoco_warnings"] == 0
    assert m["saturated_fraction"] == 0.0
    # the pushed direction: x_tilde = x_d - x is negative along +x
    assert np.min(r.x_tilde[:, 0]) < -0.8 * 5.0 / k


@pytest.mark.parametrize("mode", ["paper", "whole-body"])
def test_rigid_yields_less_than_compliant(results, mode: str) -> None:
    rigid, compliant = results[("rigid", mode)], results[("compliant", mode)]
    assert rigid.metrics["forced_peak"] < compliant.metrics["forced_peak"]


def test_astrobee_actuation_saturates_under_5_newtons() -> None:
    r = run_validation(
        ValidationConfig(behavior="rigid", actuation="astrobee", t_on_s=0.2, t_off_s=1.0, duration_s=1.5)
    )
    assert r.metrics["saturated_fraction"] > 0.3
    assert r.metrics["min_scale"] < 0.2  # 5 N is six times the 0.85 N the thrusters give on x


def test_bad_config_is_rejected_before_simulating() -> None:
    with pytest.raises(ValueError, match="behavior: unknown 'stiff'; choose one of rigid, compliant"):
        ValidationConfig(behavior="stiff")
    with pytest.raises(ValueError, match="mode: unknown"):
        ValidationConfig(mode="arm-only")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="times"):
        ValidationConfig(t_on_s=3.0, t_off_s=2.0)


def test_cli_writes_figure_and_csv_with_the_simulated_numbers(tmp_path: Path, capsys) -> None:
    rc = main(
        [
            "validate-impedance",
            "--behavior",
            "rigid",
            "--t-off",
            "1.5",
            "--duration",
            "2",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    printed = capsys.readouterr().out
    assert "RMS(x_tilde - x_tilde')" in printed
    png = tmp_path / "validate-rigid-paper.png"
    assert png.stat().st_size > 20_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with (tmp_path / "validate-rigid-paper.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2000  # one row per 1 ms physics step
    xt = np.array([float(r["x_tilde_x"]) for r in rows])
    xm = np.array([float(r["x_tilde_model_x"]) for r in rows])
    fx = np.array([float(r["f_ext_x"]) for r in rows])
    assert fx.max() == pytest.approx(5.0)
    assert np.sqrt(np.mean((xt - xm) ** 2)) <= 0.05 * np.abs(xt).max()
    assert math.isclose(np.abs(xt).max(), 5.0 / 400.0, rel_tol=0.1)


def test_cli_reports_bad_choices(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["validate-impedance", "--behavior", "stiff"])
    assert exc.value.code == 2
    assert "invalid choice: 'stiff'" in capsys.readouterr().err
