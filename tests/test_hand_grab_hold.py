"""The camera pipelines' grab steadying (``app.hand.filters.GrabHold``): while the fingers curl fast the
palm pose stays where the closing began (a monocular tracker's depth-from-shape artefact moved the
browser's webcam hand 3.6-6.2 cm as it closed on the bar), then the difference fades slowly."""

from __future__ import annotations

import numpy as np
import pytest

from app.hand.filters import GrabHold, GrabHoldConfig
from app.transforms import quat_from_axis_angle

CFG = GrabHoldConfig(rate_rad_s=1.5, settle_s=0.15, max_s=0.8, return_mps=0.03, return_rad_s=1.0)
Q0 = np.array([1.0, 0.0, 0.0, 0.0])
P0 = np.array([0.02, 0.22, 0.06])


def _fingers(curl: float) -> np.ndarray:
    f = np.zeros(11)
    f[5:] = curl
    return f


def _closing(rate_hz: float = 10.0, lurch_m: float = 0.05, turn_rad: float = 0.3) -> list[tuple]:
    """A hand held still that closes in 0.3 s after 1 s: the measured palm moves ``lurch_m`` along x
    and turns ``turn_rad`` about z in proportion to the curl (0 -> 1.5 rad), then stays 3 s."""
    out = []
    for k in range(int(4.3 * rate_hz)):
        t = k / rate_hz
        u = min(1.0, max(0.0, (t - 1.0) / 0.3))
        p = P0 + np.array([lurch_m * u, 0.0, 0.0])
        q = quat_from_axis_angle([0.0, 0.0, 1.0], turn_rad * u)
        out.append((t, 1.5 * u, p, q))
    return out


@pytest.mark.parametrize("rate_hz", [10.0, 30.0])
def test_a_hand_closing_in_place_stays_in_place_then_the_offset_fades_slowly(rate_hz: float) -> None:
    hold = GrabHold(CFG)
    shown = []
    for t, curl, p, q in _closing(rate_hz):
        ps, qs = hold.update(t, True, _fingers(curl), p, q)
        shown.append((t, ps, qs, p, q))
    during = [(ps, qs) for t, ps, qs, _, _ in shown if 1.0 <= t <= 1.45]
    assert max(float(np.linalg.norm(ps - P0)) for ps, _ in during) < 0.002
    assert max(2 * np.arccos(min(1.0, abs(float(qs @ Q0)))) for _, qs in during) < 0.01
    # afterwards the shown pose goes to the measured one no faster than return_mps / return_rad_s
    steps = [
        float(np.linalg.norm(b[1] - a[1])) / (b[0] - a[0]) for a, b in zip(shown, shown[1:], strict=False)
    ]
    assert max(steps[int(1.6 * rate_hz) :]) <= CFG.return_mps + 1e-9
    t_end, ps_end, qs_end, p_end, q_end = shown[-1]
    assert np.allclose(ps_end, p_end, atol=1e-9) and abs(float(qs_end @ q_end)) > 1 - 1e-9


def test_a_hand_that_moves_without_closing_is_followed_as_measured() -> None:
    hold = GrabHold(CFG)
    for k in range(40):
        t = k / 10.0
        p = P0 + np.array([0.3 * t, 0.0, 0.0])  # 0.3 m/s, fingers open
        ps, _ = hold.update(t, True, _fingers(0.0), p, Q0)
        assert np.array_equal(ps, p)
        assert not hold.holding


def test_off_untracked_and_a_new_track_pass_the_pose_through() -> None:
    off = GrabHold(GrabHoldConfig())
    for t, curl, p, q in _closing():
        assert off.update(t, True, _fingers(curl), p, q)[0] is p
    hold = GrabHold(CFG)
    frames = _closing()
    for t, curl, p, q in frames[:12]:  # into the closing: held
        hold.update(t, True, _fingers(curl), p, q)
    assert hold.holding
    t, curl, p, q = frames[12]
    assert hold.update(t, False, _fingers(curl), p, q)[0] is p  # lost: as measured, and forgotten
    assert not hold.holding
    with pytest.raises(ValueError, match="return_mps"):
        GrabHoldConfig(return_mps=0.0)
