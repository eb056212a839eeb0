"""MediaPipe Hands landmark records -> DeviceSamples in the camera frame (metres).

A record (one video frame), as in ``data/recordings/landmarks/hand-video-mediapipe.json`` and as the
webcam helper streams it (NDJSON, one record a line)::

    {"frame": 12, "t": 0.4, "handedness": "Left", "image": [[u, v, z] x 21], "world": [[x, y, z] x 21]}

``image``: u, v normalised to [0, 1] by the image width and height, z relative depth; ``world``: metres
about the hand's approximate centre. A record without a hand has ``handedness``/``world`` null (or
``"hands": []``, or is ``null`` itself); several hands may come as ``"hands": [{"handedness", "image",
"world"}, ...]``.

Layouts: a JSON object ``{header fields..., "frames": [records]}``, a JSON list of records, or an NDJSON
stream whose first line may be a header ``{"format": "zerog-handover.landmarks", "version": 1,
"image_size": [w, h], "mirrored": false, "fps": 30}``. Every header field is optional
(``landmark_order``, ``image_size``, ``fps``, ``mirrored``, ``labels``, ``source``); a record's time is ``t``
(seconds) or, without it, ``frame`` / fps. Where a field is missing the reader falls back as
``FALLBACKS`` says and counts it (``LandmarkParser.derived``, shown by ``handover track info``).

Bad input: in files a field of the wrong JSON type or shape (``world`` not 21 x 3 numbers) or not
finite raises TrackError naming the file, the frame and the field; well-formed but absurd hands (spread
over 0.3 m, zero-length bones) are dropped as tracking artefacts, the reason kept in
``DeviceSample.dropped``. Live streams drop bad hands and skip bad records instead of raising.

Camera frame (MediaPipe's, checked on the real recording): x image right, y image down, z away from
the camera; right-handed, so an unmirrored image of a right hand gives right-hand geometry. The legacy
API assumes a mirrored selfie image and labels that right hand "Left": with ``labels="selfie"`` the
hand's side is the opposite of its label; MediaPipe Tasks' HandLandmarker (the browser page's) labels
it "Right": ``labels="true"`` (a stream header's ``labels`` overrides the config). ``image_mirrored``
says the frames fed to MediaPipe were mirrored: the landmarks are then flipped back (x -> -x) so the
geometry is the real hand's.

Position (MediaPipe gives none in metres), ``position``:
- "image": pinhole camera with horizontal field of view ``hfov_deg``: the translation that projects
  the metric world landmarks onto the image landmarks, by linear least squares over all 21 points
  (the world landmarks are already in camera axes, so only the translation is unknown), its depth
  clamped to ``depth_range_m``.
- "fixed": the palm stays at ``fixed_depth_m`` on the optical axis; only orientation and fingers move.
"""

from __future__ import annotations

import collections
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from app.hand.frame import Side, TrackError
from app.hand.jsontext import frame_of_break
from app.hand.observation import DeviceSample, HandObservation, other_side
from app.transforms import F64

__all__ = [
    "FALLBACKS",
    "HEADER_FIELDS",
    "LANDMARK_FORMAT",
    "LandmarkConfig",
    "LandmarkParser",
    "LandmarkRecording",
    "is_landmark_record",
    "read_landmark_recording",
]

LANDMARK_FORMAT = "zerog-handover.landmarks"
HEADER_FIELDS = ("format", "version", "landmark_order", "image_size", "fps", "mirrored", "labels", "source")
# Fallbacks the reader may take, by the key ``derived`` counts them under: what each one does.
FALLBACKS: dict[str, str] = {
    "landmark_order": "not in the header: MediaPipe's 21-landmark hand order (0 wrist, 1-4 thumb, "
    "5-8 index, 9-12 middle, 13-16 ring, 17-20 pinky)",
    "image_size": "not in the header: the image aspect is LandmarkConfig.image_aspect (16:9 unless set) "
    "for the pinhole position",
    "t": "missing: time = frame / fps (the header's fps)",
    "null record": "a null entry: no hand, at the time its position gives (fps, else its neighbours)",
    "handedness": "missing or null: the side is HandConfig.assume_side",
    "image": "no image landmarks: the palm is placed at fixed_depth_m on the optical axis (position='fixed')",
}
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


class _Bad(Exception):
    """A field of the wrong JSON type or shape, or not finite (the message names the field)."""


def _show(v: object) -> str:
    try:
        s = json.dumps(v)
    except (TypeError, ValueError):
        s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


def _points(e: dict[str, Any], key: str) -> F64 | None:
    """21 x [x, y, z] landmarks (None when missing or null); _Bad when mistyped, misshapen, not finite."""
    v = e.get(key)
    if v is None:
        return None
    ok = isinstance(v, list) and len(v) == 21
    ok = ok and all(
        isinstance(p, list)
        and len(p) == 3
        and all(isinstance(x, int | float) and not isinstance(x, bool) for x in p)
        for p in v
    )
    if not ok:
        n = len(v) if isinstance(v, list) else None
        got = f"{n} entries" if n is not None and n != 21 else _show(v)
        raise _Bad(f"'{key}' must be 21 [x, y, z] landmarks, got {got}")
    a = np.array(v, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        i = int(np.flatnonzero(~np.all(np.isfinite(a), axis=1))[0])
        raise _Bad(f"'{key}'[{i}] is not finite ({_show(v[i])})")
    return a


@dataclass
class LandmarkParser:
    """Stateful record -> DeviceSample conversion (times relative to the first record, seconds).

    ``strict`` (files): a record whose time does not increase, or a field of the wrong type or shape
    or not finite, raises TrackError; otherwise (live) the record is skipped or the hand dropped.
    ``fps`` gives times to records that only carry a ``frame`` number. ``derived`` counts the
    fallbacks taken (``FALLBACKS``).
    """

    config: LandmarkConfig = field(default_factory=LandmarkConfig)
    strict: bool = True
    fps: float | None = None
    aspect: float | None = None
    mirrored: bool | None = None
    labels: Literal["selfie", "true"] | None = None
    derived: collections.Counter[str] = field(default_factory=collections.Counter)
    _t0: float | None = None
    _last: float | None = None
    _index: int = 0

    def header(self, rec: dict[str, Any]) -> None:
        """Take image size, fps, mirroring and labels from a stream header (they override the config)."""
        size = rec.get("image_size")
        if (
            isinstance(size, list)
            and len(size) == 2
            and all(isinstance(v, int | float) and not isinstance(v, bool) and v > 0 for v in size)
        ):
            self.aspect = float(size[0]) / float(size[1])
        fps = rec.get("fps")
        if isinstance(fps, int | float) and not isinstance(fps, bool) and math.isfinite(fps) and fps > 0:
            self.fps = float(fps)
        if isinstance(rec.get("mirrored"), bool):
            self.mirrored = rec["mirrored"]
        if rec.get("labels") in ("selfie", "true"):
            self.labels = rec["labels"]

    def time_of(self, rec: dict[str, Any], where: str) -> float:
        """A record's time in seconds: ``t``, else ``frame`` / fps (TrackError when neither works)."""
        t = rec.get("t")
        if t is None:
            frame = rec.get("frame")
            if isinstance(frame, int) and not isinstance(frame, bool):
                if self.fps:
                    self.derived["t"] += 1
                    return frame / self.fps
                raise TrackError(
                    f"{where}: no 't' (seconds) and no fps in the header to time 'frame' {frame}"
                )
            raise TrackError(f"{where}: landmark record without 't' (seconds) or 'frame' (with fps)")
        if not isinstance(t, int | float) or isinstance(t, bool):
            raise TrackError(f"{where}: 't' must be a number (seconds), got {_show(t)}")
        if not math.isfinite(t):
            raise TrackError(f"{where}: 't' is not finite ({t})")
        return float(t)

    def sample(self, rec: object, where: str, t_s: float | None = None) -> DeviceSample | None:
        """Convert one record; ``where`` names the file or socket and the frame in errors.

        A null record (no hand) needs its time ``t_s`` from the caller (its position in the file).
        """
        if rec is None and t_s is not None:
            t, rec = t_s, {}
        elif not isinstance(rec, dict):
            raise TrackError(f"{where}: a landmark record must be a JSON object, got {_show(rec)}")
        else:
            t = self.time_of(rec, where)
        if self._last is not None and t <= self._last:
            if self.strict:
                raise TrackError(f"{where}: time {t} s does not increase (previous {self._last} s)")
            return None
        hands_v = rec.get("hands")
        if hands_v is not None and not isinstance(hands_v, list):
            raise TrackError(f"{where}: 'hands' must be a list, got {_show(hands_v)}")
        if isinstance(hands_v, list):
            entries = hands_v
        elif rec.get("world") is None and rec.get("image") is None:
            entries = []  # a frame without a hand (our writer's null fields)
        else:
            entries = [rec]
        hands: list[HandObservation] = []
        dropped: list[str] = []
        for k, e in enumerate(entries):
            try:
                obs, why = self._hand(e)
            except _Bad as exc:
                if self.strict:
                    label = f"hands[{k}] " if isinstance(hands_v, list) else ""
                    raise TrackError(f"{where}: {label}{exc}") from None
                obs, why = None, str(exc)
            if obs is None:
                dropped.append(f"hand {k}: {why}")
            else:
                hands.append(obs)
        if self._t0 is None:
            self._t0 = t
        self._last = t
        s = DeviceSample(t - self._t0, tuple(hands), self._index, tuple(dropped))
        self._index += 1
        return s

    def _hand(self, e: object) -> tuple[HandObservation | None, str]:
        if not isinstance(e, dict):
            raise _Bad(f"a hand must be an object, got {_show(e)}")
        world = _points(e, "world")
        image = _points(e, "image")
        label = e.get("handedness")
        if label is not None and not (isinstance(label, str) and label.lower() in ("left", "right")):
            raise _Bad(f'\'handedness\' must be "Left" or "Right", got {_show(label)}')
        if world is None:
            return None, "no world landmarks (not a hand)"
        if float(np.max(np.abs(world))) > MAX_SPREAD_M:
            return None, "world landmarks spread over more than 0.3 m"
        if np.any(np.linalg.norm(world[1:] - world[_PARENTS], axis=1) < MIN_BONE_M):
            return None, "zero-length bone"
        side: Side | None = None
        if isinstance(label, str):
            lab: Side = "left" if label.lower() == "left" else "right"
            side = other_side(lab) if (self.labels or self.config.labels) == "selfie" else lab
        else:
            self.derived["handedness"] += 1
        if self.config.image_mirrored if self.mirrored is None else self.mirrored:
            world = world * np.array([-1.0, 1.0, 1.0])
            if image is not None:
                image = image * np.array([-1.0, 1.0, 1.0]) + np.array([1.0, 0.0, 0.0])
            side = None if side is None else other_side(side)
        if self.config.position == "image" and image is None:
            self.derived["image"] += 1
            origin: F64 | None = np.array([0.0, 0.0, self.config.fixed_depth_m])
        else:
            if self.config.position == "image" and self.aspect is None:
                self.derived["image_size"] += 1
            origin = self._position(world, image)
        if origin is None:
            return None, "image landmarks degenerate (no position from them)"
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
    """A parsed landmark file: its samples, header fields, the layout recognised and the fallbacks taken."""

    path: str
    samples: list[DeviceSample]
    meta: dict[str, Any]
    format: str = ""
    derived: dict[str, int] = field(default_factory=dict)


def _check_header(rec: dict[str, Any], where: str) -> None:
    if rec.get("format") not in (None, LANDMARK_FORMAT):
        raise TrackError(f"{where}: header format {rec.get('format')!r} is not {LANDMARK_FORMAT!r}")
    if rec.get("format") == LANDMARK_FORMAT and rec.get("version", 1) != 1:
        raise TrackError(f"{where}: unknown landmark stream version {rec.get('version')!r}")
    if rec.get("labels") not in (None, "selfie", "true"):
        raise TrackError(
            f'{where}: header \'labels\' must be "selfie" or "true", got {_show(rec.get("labels"))}'
        )


def _null_times(entries: list[tuple[str, object]], parser: LandmarkParser) -> list[float | None]:
    """Times for null entries (no hand) from their position: fps, else their timed neighbours."""
    known: list[float | None] = []
    for _, rec in entries:
        t: float | None = None
        if isinstance(rec, dict):
            v, frame = rec.get("t"), rec.get("frame")
            if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
                t = float(v)
            elif v is None and isinstance(frame, int) and not isinstance(frame, bool) and parser.fps:
                t = frame / parser.fps
        known.append(t)
    idx = [i for i, t in enumerate(known) if t is not None]
    steps = [
        (known[b] - known[a]) / (b - a)  # type: ignore[operator]
        for a, b in zip(idx, idx[1:], strict=False)
    ]
    step = (1.0 / parser.fps) if parser.fps else (float(np.median(steps)) if steps else None)
    out: list[float | None] = [None] * len(entries)
    for i, (where, rec) in enumerate(entries):
        if rec is not None:
            continue
        prev = max((j for j in idx if j < i), default=None)
        nxt = min((j for j in idx if j > i), default=None)
        if prev is not None and nxt is not None and not parser.fps:
            tp, tn = known[prev], known[nxt]
            assert tp is not None and tn is not None
            out[i] = tp + (tn - tp) * (i - prev) / (nxt - prev)
        elif prev is not None and step:
            out[i] = known[prev] + step * (i - prev)  # type: ignore[operator]
        elif nxt is not None and step:
            out[i] = known[nxt] - step * (nxt - i)  # type: ignore[operator]
        else:
            raise TrackError(f"{where}: null record (no hand) and no fps or timed records to give it a time")
        parser.derived["null record"] += 1
    return out


def read_landmark_recording(path: str | Path, config: LandmarkConfig | None = None) -> LandmarkRecording:
    """Read a MediaPipe landmark ``.json`` (``{header..., "frames": [...]}`` or a list) or ``.ndjson`` stream.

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
                at = f"{exc.msg} at line {exc.lineno} column {exc.colno}"
                raise TrackError(f"{path}: not JSON ({at}){frame_of_break(stripped)}") from None
        except RecursionError:
            raise TrackError(f"{path}: not a landmark file (JSON nested too deeply)") from None
    entries: list[tuple[str, object]] = []
    if isinstance(whole, dict) and isinstance(whole.get("frames"), list):
        meta = {k: v for k, v in whole.items() if k != "frames"}
        _check_header(meta, str(path))
        parser.header(meta)
        entries = [(f"{path}: frame {i}", rec) for i, rec in enumerate(whole["frames"])]
        fields = ", ".join(k for k in HEADER_FIELDS if k in meta)
        layout = "JSON {frames} " + (f"with header fields {fields}" if fields else "without header fields")
    elif isinstance(whole, list):
        entries = [(f"{path}: frame {i}", rec) for i, rec in enumerate(whole)]
        layout = "JSON list of records (no header)"
    elif whole is not None and not is_landmark_record(whole):
        raise TrackError(f"{path}: expected landmark records, got {_show(whole)}")
    else:
        for n, line in enumerate(text.splitlines(), start=1):
            if not line.strip():
                continue
            where = f"{path}:{n} (frame {len(entries)})"
            try:
                rec = json.loads(line)
            except json.JSONDecodeError as exc:
                raise TrackError(f"{where}: not JSON ({exc.msg})") from None
            except RecursionError:
                raise TrackError(f"{where}: JSON nested too deeply") from None
            if isinstance(rec, dict) and not is_landmark_record(rec):
                _check_header(rec, where)
                meta.update(rec)
                parser.header(rec)
                continue
            entries.append((where, rec))
        fields = ", ".join(k for k in HEADER_FIELDS if k in meta)
        layout = "NDJSON stream " + (f"with header fields {fields}" if meta else "without a header line")
    if "landmark_order" not in meta:
        parser.derived["landmark_order"] += 1
    times = _null_times(entries, parser) if any(rec is None for _, rec in entries) else [None] * len(entries)
    samples: list[DeviceSample] = []
    for (where, rec), t in zip(entries, times, strict=True):
        s = parser.sample(rec, where, t)
        if s is not None:
            samples.append(s)
    if not samples:
        raise TrackError(f"{path}: no landmark records")
    fmt = f"MediaPipe hand landmarks (21 points), {layout}"
    return LandmarkRecording(str(path), samples, meta, fmt, dict(sorted(parser.derived.items())))
