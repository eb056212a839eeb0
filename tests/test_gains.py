"""Gain files: the shipped presets, and every bad input named by file and field."""

from pathlib import Path

import numpy as np
import pytest

from app.control.gains import GainError, ImpedanceGains, load_gains, load_presets


def test_shipped_presets() -> None:
    presets = load_presets()
    assert set(presets) == {"rigid", "compliant"}
    rigid, compliant = presets["rigid"], presets["compliant"]
    assert np.all(np.diag(rigid.stiffness) > np.diag(compliant.stiffness))
    assert rigid.diagonal and compliant.diagonal


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "gains.toml"
    p.write_text(text)
    return p


def test_unknown_behaviour_lists_choices() -> None:
    with pytest.raises(GainError, match="behavior: unknown 'soft'; choose one of compliant, rigid"):
        load_gains("soft")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[rigid\nstiffness = 1", "not valid TOML"),
        ("[rigid]\nstiffness = [1, 2, 3]\ndamping = [1,1,1,1,1,1]", r"rigid.stiffness: shape \(3,\)"),
        (
            "[rigid]\nstiffness = [1, 1, 1, 1, 1, -1]\ndamping = [1,1,1,1,1,1]",
            "rigid.stiffness: matrix is not positive",
        ),
        ("[rigid]\nstiffness = [1, 1, 1, 1, 1, 1]", "rigid.damping: missing"),
        ("[rigid]\nstiffness = [1, 1, 1, 1, 1, 1]\ndamping = [1,1,1,1,1,1]\nstifness = 2", "unknown fields"),
        ("[rigid]\nstiffness = 'a'\ndamping = [1,1,1,1,1,1]", "rigid.stiffness"),
    ],
)
def test_bad_gain_files_name_file_and_field(tmp_path: Path, text: str, message: str) -> None:
    p = write(tmp_path, text)
    with pytest.raises(GainError, match=message) as exc:
        load_presets(p)
    assert str(p) in str(exc.value)


def test_non_symmetric_matrix_is_rejected() -> None:
    K = np.eye(6)
    K[0, 1] = 0.5
    with pytest.raises(GainError, match="not symmetric"):
        ImpedanceGains("x", K, np.eye(6))


def test_full_matrix_presets_load(tmp_path: Path) -> None:
    K = (np.eye(6) * 10 + 0.5).tolist()
    p = write(tmp_path, f"[coupled]\nstiffness = {K}\ndamping = [1,1,1,1,1,1]\n")
    g = load_presets(p)["coupled"]
    assert not g.diagonal
    assert g.stiffness[0, 1] == 0.5
