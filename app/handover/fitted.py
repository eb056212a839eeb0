"""How real hands move, fitted to the recordings the project carries, for the virtual participants.

``python -m app.handover.fitted`` reads every real recording in ``data/recordings/`` (Leap Motion and
MediaPipe, through the project's own readers into HandFrames: palm in metres, world frame; grab and
pinch 0..1) and writes ``participant_fit.toml`` beside this file; the virtual participants draw from
that file (``ParticipantParams.sample``), so nothing reads the recordings at run time, and a test
checks that refitting reproduces it. What is measured, per recording (duplicates of one take count
once):

- **tremor** (m): the RMS, per axis, of the palm's deviation from its own 0.2 s centred moving average,
  over the frames where the palm moves slower than 0.05 m/s (the hand is held still; what remains is
  physiological tremor plus the tracker's noise: an upper bound on tremor);
- **grip timing** (s): every rise of the hand's closure (max of grab and pinch) from below 0.2 to above
  0.8, timed from its last sample below 0.2 to its first above 0.8 (how long a person takes to close);
- **hesitation** (s): every still period (speed below 0.03 m/s for at least 0.1 s) that ends in a
  movement (speed above 0.1 m/s): how long a person holds still before acting. The recordings have no
  stimulus, so a reaction time proper cannot be measured; this hold is its stand-in;
- **placement error** (m): at the end of every movement (speed above 0.1 m/s, then below 0.03 m/s),
  the distance between where the palm first stops and where it settles (its mean over the next 0.3 s):
  the correction a person makes after arriving, i.e. how far off the first placement was;
- **movement speed** (m/s): the peak palm speed of every movement from one still period to the next
  that passes 0.1 m/s, the positions first smoothed by a 0.1 s centred moving average (tracker jitter
  would inflate a raw peak). The virtual hand's moves peak at their speed. Moves that never reach
  0.1 m/s are not counted, so the slow end is under-represented.

Each quantity gets a log-normal fit (mu, sigma of the natural log of the values: maximum likelihood,
sigma with one degree of freedom taken), stating how many values it came from and their range; a draw
outside that range is drawn again (a virtual person never goes beyond what a real hand was seen to
do). The samples are small (a handful of takes), which the file says; the point is that the virtual
people err with the sizes and timings real hands show, not a population estimate.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["FIT_FILE", "Fit", "LogNormal", "fit_recordings", "load_fit", "measure"]

FIT_FILE = Path(__file__).with_name("participant_fit.toml")
RECORDINGS = Path(__file__).resolve().parents[2] / "data" / "recordings"
#: Copies of another take (same frames, another layout): counted once.
DUPLICATES = ("PinchGesture-57fps-packed.json.lz",)
#: Not takes of a moving hand: single frames of the hand video, each held still, as the browser page
#: tracks them (``tools/web_landmarks.py``, for the webcam test); their "motion" is the cuts between.
NOT_TAKES = ("hand-video-mediapipe-web.json",)
STILL_MPS, MOVING_MPS, HOLD_MPS = 0.03, 0.1, 0.05
QUANTITIES = ("tremor_m", "grip_s", "hesitation_s", "placement_m", "move_speed_mps")


@dataclass(frozen=True)
class LogNormal:
    """A log-normal distribution: ``mu``, ``sigma`` of ln(x) (x in SI units), truncated to the range
    ``lo`` .. ``hi`` of the ``n`` values fitted."""

    mu: float
    sigma: float
    n: int
    lo: float = 0.0
    hi: float = math.inf

    @staticmethod
    def fit(values: list[float]) -> LogNormal:
        v = np.asarray([v for v in values if v > 0.0], dtype=float)
        if len(v) < 2:
            raise ValueError(f"a log-normal fit needs at least 2 positive values, got {len(v)}")
        x = np.log(v)
        return LogNormal(float(x.mean()), float(x.std(ddof=1)), len(x), float(v.min()), float(v.max()))

    def sample(self, rng: np.random.Generator) -> float:
        """One draw inside ``lo`` .. ``hi`` (redrawn up to 20 times, then clipped)."""
        x = math.exp(rng.normal(self.mu, self.sigma))
        for _ in range(20):
            if self.lo <= x <= self.hi:
                return x
            x = math.exp(rng.normal(self.mu, self.sigma))
        return min(max(x, self.lo), self.hi)

    @property
    def median(self) -> float:
        return math.exp(self.mu)


@dataclass(frozen=True)
class Fit:
    """The fitted distributions (module docs), one per quantity."""

    tremor_m: LogNormal
    grip_s: LogNormal
    hesitation_s: LogNormal
    placement_m: LogNormal
    move_speed_mps: LogNormal


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) index pairs (end exclusive) of the True runs of ``mask``."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def measure(t: np.ndarray, p: np.ndarray, closure: np.ndarray) -> dict[str, list[float]]:
    """The module's five measurements on one tracked stretch: times (s), palm (n, 3) m, closure 0..1."""
    out: dict[str, list[float]] = {q: [] for q in QUANTITIES}
    if len(t) < 10:
        return out
    dt = np.diff(t)
    speed = np.concatenate([[0.0], np.linalg.norm(np.diff(p, axis=0), axis=1) / np.maximum(dt, 1e-6)])
    # tremor: deviation from a 0.2 s centred moving average where the hand is held
    half = max(1, int(round(0.1 / float(np.median(dt)))))
    kernel = np.ones(2 * half + 1) / (2 * half + 1)
    held = speed < HOLD_MPS
    if held.sum() >= 4 * half:
        smooth = np.column_stack([np.convolve(p[:, k], kernel, mode="same") for k in range(3)])
        inner = held.copy()
        inner[:half], inner[-half:] = False, False
        if inner.sum() >= 2 * half:
            out["tremor_m"].append(float(np.sqrt(np.mean((p[inner] - smooth[inner]) ** 2))))
    # grip timing: rises of the closure from < 0.2 to > 0.8
    low = None
    for i, c in enumerate(closure):
        if c < 0.2:
            low = i
        elif c > 0.8 and low is not None:
            out["grip_s"].append(float(t[i] - t[low]))
            low = None
    # hesitation and placement, from the still and moving stretches
    still = _runs(speed < STILL_MPS)
    for a, b in still:
        moved_before = a > 0 and speed[:a].max() > MOVING_MPS
        if t[b - 1] - t[a] >= 0.1 and b < len(t) and speed[b:].max() > MOVING_MPS:
            out["hesitation_s"].append(float(t[b - 1] - t[a]))
        if moved_before:
            end = np.searchsorted(t, t[a] + 0.3)
            if end - a >= 3:
                out["placement_m"].append(float(np.linalg.norm(p[a] - p[a:end].mean(axis=0))))
    # movement speed: the peak of the smoothed speed between one still period and the next
    half = max(1, int(round(0.05 / float(np.median(dt)))))
    kernel = np.ones(2 * half + 1) / (2 * half + 1)
    p_smooth = np.column_stack([np.convolve(p[:, k], kernel, mode="same") for k in range(3)])
    speed_smooth = np.concatenate(
        [[0.0], np.linalg.norm(np.diff(p_smooth, axis=0), axis=1) / np.maximum(dt, 1e-6)]
    )
    for (_a0, b0), (a1, _b1) in itertools.pairwise(still):
        if speed[b0:a1].max() > MOVING_MPS:
            out["move_speed_mps"].append(float(speed_smooth[b0:a1].max()))
    return out


def fit_recordings(root: Path = RECORDINGS) -> tuple[Fit, dict[str, dict[str, int]]]:
    """Fit every quantity over every real recording under ``root``; also returns how many values each
    recording gave (``{file: {quantity: n}}``)."""
    from app.hand.filters import GrabHoldConfig
    from app.hand.pipeline import HandConfig
    from app.hand.sources import open_source

    # the people's own motion: the camera pipelines' grab steadying (a display aid) off
    config = HandConfig(camera_grab_hold=GrabHoldConfig())
    values: dict[str, list[float]] = {q: [] for q in QUANTITIES}
    per: dict[str, dict[str, int]] = {}
    # the hand recordings (Leap, MediaPipe landmarks); not the README, nor the hand video beside them
    skip = {".md", ".mp4", ".y4m", ".mjpeg", ".webm"}
    for path in sorted(p for p in root.rglob("*") if p.is_file() and p.suffix.lower() not in skip):
        if path.name in DUPLICATES or path.name in NOT_TAKES:
            continue
        src = open_source(path, config)
        src.open()
        try:
            frames = list(src)
        finally:
            src.close()
        got = {q: 0 for q in QUANTITIES}
        for a, b in _runs(np.array([f.tracked for f in frames], dtype=bool)):
            seg = frames[a:b]
            t = np.array([f.t_s for f in seg])
            p = np.array([f.p_world_palm for f in seg])
            c = np.array([max(f.grab, f.pinch) for f in seg])
            for q, vs in measure(t, p, c).items():
                values[q].extend(vs)
                got[q] += len(vs)
        per[path.relative_to(root).as_posix()] = got
    fit = Fit(**{q: LogNormal.fit(values[q]) for q in QUANTITIES})
    return fit, per


def _toml(fit: Fit, per: dict[str, dict[str, int]]) -> str:
    lines = [
        "# Fitted by `python -m app.handover.fitted` from data/recordings/ (see app/handover/fitted.py).",
        "# Log-normal: mu, sigma of ln(value) (SI units: m, s, m/s); n values fitted, lo..hi their range.",
        "",
    ]
    for q in QUANTITIES:
        d: LogNormal = getattr(fit, q)
        lines += [f"[{q}]", f"mu = {d.mu:.6f}", f"sigma = {d.sigma:.6f}", f"n = {d.n}",
                  f"lo = {d.lo:.6g}", f"hi = {d.hi:.6g}", f"# median {d.median:.4g}", ""]  # fmt: skip
    lines.append("# values per recording")
    for name, got in per.items():
        lines.append(f"# {name}: " + ", ".join(f"{q} {n}" for q, n in got.items()))
    return "\n".join(lines) + "\n"


def load_fit(path: Path = FIT_FILE) -> Fit:
    """The committed fit (``participant_fit.toml``)."""
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    return Fit(
        **{
            q: LogNormal(
                mu=float(data[q]["mu"]),
                sigma=float(data[q]["sigma"]),
                n=int(data[q]["n"]),
                lo=float(data[q]["lo"]),
                hi=float(data[q]["hi"]),
            )
            for q in QUANTITIES
        }
    )


if __name__ == "__main__":
    f, per = fit_recordings()
    FIT_FILE.write_text(_toml(f, per), encoding="utf-8")
    print(FIT_FILE.read_text(encoding="utf-8"))
