"""The study package stands alone: no app/, MuJoCo or viser behind any of its modules."""

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def test_study_imports_neither_app_nor_simulation_nor_ui() -> None:
    code = (
        "import sys, study, study.config, study.schedule, study.questionnaire, study.store, "
        "study.recorder, study.export\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in {'app', 'mujoco', 'viser', 'pinocchio'})\n"
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
