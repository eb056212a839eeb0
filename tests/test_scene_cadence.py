"""How often a participant's scene reaches the page when the session runs in its own process.

The child publishes on its 100 Hz control ticks; the parent's scene worker pushes what arrives. Two
60 Hz clocks used to beat: the child sent "at least a period apart" (every second 10 ms tick: 50 Hz)
and the worker sampled on its own clock, so a participant saw 50 frames a second where the thread
sessions gave 60.
"""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager
from typing import Any

from app.session._process import next_due
from app.web._server import SceneWorker


def _sends(ticks_s: list[float], period: float, changed: frozenset[int] = frozenset()) -> list[float]:
    """The tick times (s) at which the child sends, as its ``on_tick`` decides."""
    due, out = -1.0, []
    for i, now in enumerate(ticks_s):
        if i in changed or now >= due - 1e-3:
            due = next_due(due, now, period)
            out.append(now)
    return out


def test_sixty_a_second_on_the_control_grid() -> None:
    ticks = [k * 0.01 for k in range(1000)]  # 10 s of 100 Hz control ticks
    sent = _sends(ticks, 1 / 60)
    assert len(sent) == 600  # 60 a second, not 50
    gaps = {round(b - a, 3) for a, b in zip(sent, sent[1:], strict=False)}
    assert gaps == {0.01, 0.02}


def test_a_change_sent_early_and_a_stall_make_no_burst() -> None:
    ticks = [k * 0.01 for k in range(300)] + [4.0 + k * 0.01 for k in range(300)]  # a 1 s stall at 3 s
    changed = frozenset(range(10, 40))  # the phase changed on 30 ticks in a row: each sent at once
    sent = _sends(ticks, 1 / 60, changed)
    assert all(t in sent for t in (ticks[i] for i in changed))
    after_changes = [t for t in sent if 0.4 <= t < 1.4]
    assert len(after_changes) == 60  # the rate resumes at once, not after the changes' credit runs out
    after_stall = [t for t in sent if 4.0 <= t < 4.1]
    assert len(after_stall) == 6  # one at the first tick, then the rate: no catching up


class _Server:
    @contextmanager
    def atomic(self) -> Any:
        yield

    def flush(self) -> None:
        pass


def test_the_worker_refreshes_on_kicks_no_sooner_than_half_a_period() -> None:
    seen: list[float] = []
    worker = SceneWorker(_Server(), seen.append, 1.0, "test")  # type: ignore[arg-type]  # its clock: 1 Hz
    stop = threading.Event()

    def kicker() -> None:
        while not stop.is_set():
            worker.kick()
            time.sleep(0.005)

    th = threading.Thread(target=kicker, daemon=True)
    worker.start()
    th.start()
    time.sleep(2.2)
    stop.set()
    th.join()
    worker.stop()
    gaps = [b - a for a, b in zip(seen, seen[1:], strict=False)]
    assert min(gaps) >= worker.min_gap_s - 1e-3  # kicks never push it past its cap (0.5 s here)
    # the clock alone refreshes at 0, 1 and 2 s; the kicks every half second (0, 0.5, ..., 2.0)
    assert len([t for t in seen if t < seen[0] + 2.1]) >= 4
