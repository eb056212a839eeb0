"""MediaPipe Hands landmark records -> DeviceSamples in the camera frame (metres).

A record (one video frame), as in ``shared/data/landmarks/hand-video-mediapipe.json`` and as the
webcam helper streams it (NDJSON, one record a line)::

    {"frame": 12, "t": 0.4, "handedness": "Left", "image": [[u, v, z] x 21], "world": [[x, y, z] x 21]}

``image``: u, v normalised to [0, 1] by the image width and height, z relative depth; ``world``: metres
about the hand's approximate centre. A record without a hand has ``handedness``/``world`` null (or
``"hands": []``); several hands may come as ``"hands": [{"handedness", "image", "world"}, ...]``.
An NDJSON stream may start with a header ``{"format": "zerog-handover.landmarks", "version": 1,
"image_size": [w, h], "mirrored": false, "fps": 30}``.

Camera frame (MediaPipe's, checked on the real recording): x image right, y image down, z away from
the camera; right-handed, so an unmirrored image of a right hand gives right-hand geometry. The legacy
API assumes a mirrored selfie image and labels that right hand "Left": with ``labels="selfie"`` the
hand's side is the opposite of its label. ``image_mirrored`` says the frames fed to MediaPipe were
mirrored: the landmarks are then flipped back (x -> -x) so the geometry is the real hand's.

Position (MediaPipe gives none in metres), ``position``:
- "image": pinhole camera with horizontal field of view ``hfov_deg``: the translation that projects
  the metric world landmarks onto the image landmarks, by linear least squares over all 21 points
  (the world landmarks are already in camera axes, so only the translation is unknown), its depth
  clamped to ``depth_range_m``.
- "fixed": the palm stays at ``fixed_depth_m`` on the optical axis; only orientation and fingers move.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from app.hand.frame import Side, TrackError
from app.hand.observation import DeviceSample, HandObservation, other_side
from app.transforms import F64

__all__ = [
    "LANDMARK_FORMAT",
    "LandmarkConfig",
    "LandmarkParser",
    "LandmarkRecording",
    "is_landmark_record",
    "read_landmark_recording",
]

LANDMARK_FORMAT = "zerog-handover.landmarks"
_PALM = [0, 5, 9, 13, 17]
_PARENTS = np.array([0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 0, 13, 14, 15, 0, 17, 18, 19])
MIN_BONE_M = 1e-3
MAX_SPREAD_M = 0.3


@dataclass(frozen=True)
class LandmarkConfig:
    """How MediaPipe records become camera-frame observations (see the module docstring).

    labels: "selfie" (legacy MediaPipe: the label names the opposite hand of the image's geometry) or
        "true" (the label is the hand's side in the image).
    image_mirrored: the frames given to MediaPipe were mirrored left-right (a stream header's
        ``mirrored`` overrides it).
    position: "image" (pinhole estimate) or "fixed".
    hfov_deg: horizontal field of view of the camera, degrees.
    image_aspect: width / height of the frames (a stream header's image_size overrides it).
    depth_range_m: clamp of the estimated palm depth, metres.
    fixed_depth_m: palm depth in "fixed" mode, metres.
    """

    labels: Literal["selfie", "true"] = "selfie"
    image_mirrored: bool = False
    position: Literal["image", "fixed"] = "image"
    hfov_deg: float = 60.0
    image_aspect: float = 16.0 / 9.0
    depth_range_m: tuple[float, float] = (0.15, 1.5)
    fixed_depth_m: float = 0.5

    def __post_init__(self) -> None:
        if self.labels not in ("selfie", "true"):
            raise ValueError(f"LandmarkConfig.labels must be 'selfie' or 'true', got {self.labels!r}")
        if self.position not in ("image", "fixed"):
            raise ValueError(f"LandmarkConfig.position must be 'image' or 'fixed', got {self.position!r}")
        if not (isinstance(self.hfov_deg, int | float) and 10.0 <= self.hfov_deg <= 170.0):
            raise ValueError(f"LandmarkConfig.hfov_deg must be in 10..170 degrees, got {self.hfov_deg!r}")
        if not (isinstance(self.image_aspect, int | float) and 0.2 <= self.image_aspect <= 5.0):
            raise ValueError(f"LandmarkConfig.image_aspect must be in 0.2..5, got {self.image_aspect!r}")
        lo, hi = self.depth_range_m
        if not (0.0 < lo < hi):
            raise ValueError(
                f"LandmarkConfig.depth_range_m must be 0 < near < far, got {self.depth_range_m!r}"
            )
        if not (lo <= self.fixed_depth_m <= hi):
            raise ValueError("LandmarkConfig.fixed_depth_m must lie inside depth_range_m")


def is_landmark_record(rec: object) -> bool:
    """True for a landmark record (a frame with ``world``/``image``, or ``hands`` of them, and a time)."""
    if not isinstance(rec, dict) or "pointables" in rec:
        return False
    if any(k in rec for k in ("world", "image", "handedness")):
        return True
    return isinstance(rec.get("hands"), list) and ("t" in rec or "frame" in rec)


def _points(value: object) -> F64 | None:
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if a.shape != (21, 3) or not np.all(np.isfinite(a)):
        return None
    return a


@dataclass
class LandmarkParser:
    """Stateful record -> DeviceSample conversion (times relative to the first record, seconds).

    ``strict`` (files): a record whose time does not increase raises TrackError; otherwise (live) it
    is skipped. ``fps`` gives times to records that only carry a ``frame`` number.
    """

    config: LandmarkConfig = field(default_factory=LandmarkConfig)
    strict: bool = True
    fps: float | None = None
    aspect: float | None = None
    mirrored: bool | None = None
    _t0: float | None = None
    _last: float | None = None
    _index: int = 0

    def header(self, rec: dict[str, Any]) -> None:
        """Take image size, fps and mirroring from a stream header (they override the config)."""
        size = rec.get("image_size")
        if (
            isinstance(size, list)
            and len(size) == 2
            and all(isinstance(v, int | float) and v > 0 for v in size)
        ):
            self.aspect = float(size[0]) / float(size[1])
        fps = rec.get("fps")
        if isinstance(fps, int | float) and fps > 0:
            self.fps = float(fps)
        if isinstance(rec.get("mirrored"), bool):
            self.mirrored = rec["mirrored"]

    def _time(self, rec: dict[str, Any], where: str) -> float:
        t = rec.get("t")
        if t is None and isinstance(rec.get("frame"), int) and self.fps:
            return rec["frame"] / self.fps
        if not isinstance(t, int | float) or isinstance(t, bool) or not math.isfinite(t):
            raise TrackError(f"{where}: landmark record without a finite time 't' (seconds)")
        return float(t)

    def sample(self, rec: object, where: str) -> DeviceSample | None:
        """Convert one record; ``where`` names the file or socket and the frame in errors."""
        if not isinstance(rec, dict):
            raise TrackError(f"{where}: a landmark record must be a JSON object, got {type(rec).__name__}")
        t = self._time(rec, where)
        if self._last is not None and t <= self._last:
            if self.strict:
                raise TrackError(f"{where}: time {t} s does not increase (previous {self._last} s)")
            return None
        if self._t0 is None:
            self._t0 = t
        self._last = t
        if isinstance(rec.get("hands"), list):
            entries = rec["hands"]
        elif rec.get("world") is None and rec.get("image") is None:
            entries = []
        else:
            entries = [rec]
        hands: list[HandObservation] = []
        dropped: list[str] = []
        for k, e in enumerate(entries):
            obs, why = self._hand(e)
            if obs is None:
                dropped.append(f"hand {k}: {why}")
            else:
                hands.append(obs)
        s = DeviceSample(t - self._t0, tuple(hands), self._index, tuple(dropped))
        self._index += 1
        return s

    def _hand(self, e: object) -> tuple[HandObservation | None, str]:
        if not isinstance(e, dict):
            return None, "not an object"
        world = _points(e.get("world"))
        image = _points(e.get("image"))
        if world is None:
            return None, "world landmarks missing, not 21x3 or not finite"
        if float(np.max(np.abs(world))) > MAX_SPREAD_M:
            return None, "world landmarks spread over more than 0.3 m"
        if np.any(np.linalg.norm(world[1:] - world[_PARENTS], axis=1) < MIN_BONE_M):
            return None, "zero-length bone"
        label = e.get("handedness")
        side: Side | None = None
        if isinstance(label, str) and label.lower() in ("left", "right"):
            lab: Side = "left" if label.lower() == "left" else "right"
            side = other_side(lab) if self.config.labels == "selfie" else lab
        if self.config.image_mirrored if self.mirrored is None else self.mirrored:
            world = world * np.array([-1.0, 1.0, 1.0])
            if image is not None:
                image = image * np.array([-1.0, 1.0, 1.0]) + np.array([1.0, 0.0, 0.0])
            side = None if side is None else other_side(side)
        origin = self._position(world, image)
        if origin is None:
            return None, "image landmarks missing or degenerate (needed for position='image')"
        kp = world + origin
        return HandObservation(side=side, p_palm=kp[_PALM].mean(axis=0), keypoints=kp), ""

    def _position(self, world: F64, image: F64 | None) -> F64 | None:
        """Camera-frame position of the world landmarks' origin (m): least-squares translation T.

        With the world landmarks W (metric, camera axes) and normalised image points (x_n, y_n) of a
        pinhole camera, x_n = (W_x + T_x) / (W_z + T_z), and likewise y: linear in T, 42 equations.
        """
        cfg = self.config
        if cfg.position == "fixed":
            return np.array([0.0, 0.0, cfg.fixed_depth_m])
        if image is None:
            return None
        aspect = self.aspect or cfg.image_aspect
        k = 2.0 * math.tan(math.radians(cfg.hfov_deg) / 2.0)  # image width / depth
        xn = (image[:, 0] - 0.5) * k
        yn = (image[:, 1] - 0.5) * (k / aspect)
        n = len(world)
        A = np.zeros((2 * n, 3))
        A[:n, 0] = 1.0
        A[:n, 2] = -xn
        A[n:, 1] = 1.0
        A[n:, 2] = -yn
        b = np.concatenate((xn * world[:, 2] - world[:, 0], yn * world[:, 2] - world[:, 1]))
        T, _, rank, _ = np.linalg.lstsq(A, b, rcond=None)
        if rank < 3 or not np.all(np.isfinite(T)):
            return None
        lo, hi = cfg.depth_range_m
        if not (lo <= T[2] <= hi):
            T = T * (min(hi, max(lo, T[2])) / T[2]) if T[2] > 0 else np.array([0.0, 0.0, cfg.fixed_depth_m])
        return np.asarray(T, dtype=np.float64)


@dataclass(frozen=True)
class LandmarkRecording:
    """A parsed landmark file: its samples and header fields."""

    path: str
    samples: list[DeviceSample]
    meta: dict[str, Any]


def read_landmark_recording(path: str | Path, config: LandmarkConfig | None = None) -> LandmarkRecording:
    """Read a MediaPipe landmark ``.json`` (``{..., "frames": [...]}``) or ``.ndjson`` stream.

    Raises TrackError naming the file and the frame when the content is not valid.
    """
    path = Path(path)
    parser = LandmarkParser(config or LandmarkConfig(), strict=True)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise TrackError(f"{path}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise TrackError(f"{path}: not text ({exc.reason} at byte {exc.start})") from None
    samples: list[DeviceSample] = []
    meta: dict[str, Any] = {}
    stripped = text.strip()
    if not stripped:
        raise TrackError(f"{path}: empty file")
    whole: Any = None
    if path.suffix != ".ndjson":
        try:
            whole = json.loads(stripped)
        except json.JSONDecodeError as exc:
            if "\n" not in stripped:
                raise TrackError(
                    f"{path}: not JSON ({exc.msg} at line {exc.lineno} column {exc.colno})"
                ) from None
    if isinstance(whole, dict) and isinstance(whole.get("frames"), list):
        meta = {k: v for k, v in whole.items() if k != "frames"}
        parser.header(meta)
        for i, rec in enumerate(whole["frames"]):
            s = parser.sample(rec, f"{path}: frame {i}")
            if s is not None:
                samples.append(s)
    elif isinstance(whole, list):
        for i, rec in enumerate(whole):
            s = parser.sample(rec, f"{path}: frame {i}")
            if s is not None:
                samples.append(s)
    elif whole is not None and not isinstance(whole, dict):
        raise TrackError(f"{path}: expected landmark records, got a JSON {type(whole).__name__}")
    else:
        for n, line in enumerate(text.splitlines(), start=1):
            if not line.strip():
                continue
            where = f"{path}:{n} (frame {len(samples)})"
            try:
                rec = json.loads(line)
            except json.JSONDecodeError as exc:
                raise TrackError(f"{where}: not JSON ({exc.msg})") from None
            if isinstance(rec, dict) and not is_landmark_record(rec):
                if rec.get("format") not in (None, LANDMARK_FORMAT):
                    raise TrackError(
                        f"{where}: header format {rec.get('format')!r} is not {LANDMARK_FORMAT!r}"
                    )
                if rec.get("version", 1) != 1:
                    raise TrackError(f"{where}: unknown landmark stream version {rec.get('version')!r}")
                meta.update(rec)
                parser.header(rec)
                continue
            s = parser.sample(rec, where)
            if s is not None:
                samples.append(s)
    if not samples:
        raise TrackError(f"{path}: no landmark records")
    return LandmarkRecording(str(path), samples, meta)
