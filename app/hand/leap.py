"""Leap Motion frames (WebSocket protocol v1..v6 and leapjs-playback recordings) -> DeviceSamples.

Leap frames are JSON objects in the Leap device frame: millimetres, right-handed, +y up, +z towards
the user, +x to the user's right, origin at the top centre of the device; ``timestamp`` in
microseconds. Here they become ``DeviceSample``s in the same axes but metres and seconds.

Recording formats read here:
- ``.json.lz``: ``LZString.compressToBase64(JSON.stringify({metadata, frames}))`` (leapjs-playback).
  ``metadata.formatVersion`` 2 ("packed"): ``frames[0]`` is a key schema, every later frame a
  positional array; formatVersion 1 (or none): frames are plain objects (or JSON strings of them).
- ``.ldj``: newline-delimited JSON, first line ``{"version": 1}``, then one raw WebSocket message per line.
- ``.json``: a plain list of frame objects, or the uncompressed ``{metadata, frames}`` object.

Skeletal frames (pointables with ``carpPosition`` .. ``btipPosition``) give 21 keypoints; frames without
them give fingertips (``tipPosition``) and, where the service reports them, grab/pinch strengths.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.hand.frame import Side, TrackError
from app.hand.lzdecode import LZStringError, decompress_from_base64
from app.hand.observation import DeviceSample, HandObservation, finite_vec, unit_vec
from app.transforms import F64

__all__ = [
    "LeapFrameParser",
    "LeapRecording",
    "is_leap_frame",
    "leap_frames_from_json",
    "looks_ndjson",
    "read_leap_recording",
    "unpack_playback",
]

MM = 1e-3
US = 1e-6
_JOINT_KEYS = ("carpPosition", "mcpPosition", "pipPosition", "dipPosition", "btipPosition")
MAX_PALM_RANGE_M = 1.0  # a palm this far from the device is a tracking artefact, not a hand
MAX_KEYPOINT_SPREAD_M = 0.3  # no joint of a real hand is this far from its palm
MIN_BONE_M = 1e-3  # bones shorter than this make the skeleton unusable for retargeting


@dataclass(frozen=True)
class LeapRecording:
    """A parsed Leap recording: its samples and what the file said about itself."""

    path: str
    samples: list[DeviceSample]
    meta: dict[str, Any] = field(default_factory=dict)


def is_leap_frame(rec: object) -> bool:
    """True for a Leap tracking frame (not a service message such as ``{"version": 6}``)."""
    return isinstance(rec, dict) and ("hands" in rec or "pointables" in rec) and "timestamp" in rec


def _strength(value: object) -> float | None:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
    if not math.isfinite(v):
        return None
    return min(1.0, max(0.0, v))


def _finger_type(p: dict[str, Any], hand_id: object) -> int | None:
    """Finger type 0 thumb .. 4 pinky: ``type``, else ``id % 10`` where ids follow handId*10 + type."""
    t = p.get("type")
    if isinstance(t, int) and 0 <= t <= 4:
        return t
    pid = p.get("id")
    if isinstance(pid, int) and isinstance(hand_id, int) and pid // 10 == hand_id and pid % 10 <= 4:
        return pid % 10
    return None


def _skeleton(fingers: dict[int, dict[str, Any]]) -> tuple[F64 | None, str]:
    """21 MediaPipe-ordered keypoints (mm) from the five fingers' joint positions, or None and why."""
    if len(fingers) < 5 or not all(k in fingers for k in range(5)):
        return None, "not all five fingers"
    joints = np.empty((5, 5, 3))
    for k in range(5):
        for j, key in enumerate(_JOINT_KEYS):
            v = finite_vec(fingers[k].get(key), 3)
            if v is None:
                return None, f"finger {k} {key} missing or not finite"
            joints[k, j] = v
    kp = np.empty((21, 3))
    kp[0] = joints[1:, 0].mean(axis=0)  # wrist: the carpal ends of the four metacarpals
    kp[1:5] = joints[0, 1:5]  # thumb: Leap's thumb metacarpal has zero length (carp == mcp)
    for k in range(1, 5):
        kp[1 + 4 * k : 5 + 4 * k] = joints[k, 1:5]
    return kp, ""


def _bones_ok(kp: F64) -> bool:
    """No zero-length bone among the 20 bones of the 21-point skeleton (metres)."""
    parents = np.array([0, 1, 2, 3, 0, 5, 6, 7, 0, 9, 10, 11, 0, 13, 14, 15, 0, 17, 18, 19])
    lengths = np.linalg.norm(kp[1:] - kp[parents], axis=1)
    return bool(np.all(lengths >= MIN_BONE_M))


def parse_hand(h: dict[str, Any], pointables: Sequence[dict[str, Any]]) -> tuple[HandObservation | None, str]:
    """One Leap hand object (and its pointables) -> HandObservation in metres, or None and the reason."""
    hid = h.get("id")
    palm = finite_vec(h.get("palmPosition"), 3)
    if palm is None:
        return None, f"hand {hid}: palmPosition missing or not finite"
    palm = palm * MM
    if float(np.linalg.norm(palm)) > MAX_PALM_RANGE_M:
        return None, f"hand {hid}: palmPosition {np.round(palm, 3).tolist()} m is out of range"
    normal = unit_vec(h.get("palmNormal"))
    direction = unit_vec(h.get("direction"))
    if normal is None or direction is None:
        return None, f"hand {hid}: palmNormal/direction missing, zero or not finite"
    t = h.get("type")
    side: Side | None = t if t in ("left", "right") else None
    mine = [p for p in pointables if isinstance(p, dict) and p.get("handId") == hid and not p.get("tool")]
    typed: dict[int, dict[str, Any]] = {}
    tips = np.full((5, 3), np.nan)
    n_tips = 0
    for p in mine:
        tip = finite_vec(p.get("btipPosition", p.get("tipPosition")), 3)
        if tip is not None:
            n_tips += 1
        k = _finger_type(p, hid)
        if k is None or k in typed:
            continue
        typed[k] = p
        if tip is not None:
            tips[k] = tip * MM
    note = ""
    keypoints: F64 | None = None
    if any(key in p for p in mine for key in _JOINT_KEYS):
        kp, why = _skeleton(typed)
        if kp is not None:
            kp = kp * MM
            if float(np.max(np.linalg.norm(kp - palm, axis=1))) > MAX_KEYPOINT_SPREAD_M:
                note = f"hand {hid}: skeleton joints far from the palm, using fingertips"
            elif not _bones_ok(kp):
                note = f"hand {hid}: zero-length bone in skeleton, using fingertips"
            else:
                keypoints = kp
        else:
            note = f"hand {hid}: incomplete skeleton ({why}), using fingertips"
    if not typed:
        tips_out: F64 | None = None
    else:
        far = np.linalg.norm(tips - palm, axis=1) > MAX_KEYPOINT_SPREAD_M
        tips[far] = np.nan
        tips_out = tips
    r = finite_vec([h.get("sphereRadius")], 1)
    sphere = float(r[0]) * MM if r is not None and r[0] > 0 else None
    obs = HandObservation(
        side=side,
        p_palm=palm,
        normal=normal,
        direction=direction,
        keypoints=keypoints,
        tips=tips_out,
        n_tips=n_tips,
        grab=_strength(h.get("grabStrength")),
        pinch=_strength(h.get("pinchStrength")),
        sphere_radius_m=sphere,
        hand_id=hid if isinstance(hid, int) else None,
    )
    return obs, note


class LeapFrameParser:
    """Stateful Leap frame -> DeviceSample conversion: times relative to the first frame, in seconds.

    ``strict`` (files): a frame whose time does not increase raises TrackError; otherwise (live) it
    is skipped (``sample`` returns None).
    """

    def __init__(self, strict: bool = True) -> None:
        self.strict = strict
        self._t0_us: float | None = None
        self._last_us: float | None = None
        self._index = 0

    def sample(self, rec: object, where: str) -> DeviceSample | None:
        """Convert one frame object; ``where`` names the file or socket and the frame in errors."""
        if not isinstance(rec, dict):
            raise TrackError(f"{where}: a Leap frame must be a JSON object, got {type(rec).__name__}")
        try:
            ts = float(rec["timestamp"])
        except (KeyError, TypeError, ValueError):
            raise TrackError(f"{where}: Leap frame without a numeric 'timestamp'") from None
        if not math.isfinite(ts):
            raise TrackError(f"{where}: Leap frame timestamp is not finite")
        hands = rec.get("hands", [])
        pointables = rec.get("pointables", [])
        if not isinstance(hands, list) or not isinstance(pointables, list):
            raise TrackError(f"{where}: 'hands' and 'pointables' must be lists")
        if self._last_us is not None and ts <= self._last_us:
            if self.strict:
                raise TrackError(
                    f"{where}: timestamp {ts:.0f} us does not increase (previous {self._last_us:.0f} us)"
                )
            return None
        if self._t0_us is None:
            self._t0_us = ts
        self._last_us = ts
        obs: list[HandObservation] = []
        dropped: list[str] = []
        for h in hands:
            if not isinstance(h, dict):
                dropped.append(f"hand entry is {type(h).__name__}, not an object")
                continue
            o, note = parse_hand(h, pointables)
            if o is not None:
                obs.append(o)
            if note:
                dropped.append(note)
        s = DeviceSample((ts - self._t0_us) * US, tuple(obs), self._index, tuple(dropped))
        self._index += 1
        return s


def _unpack(schema: Sequence[Any], values: object, where: str) -> dict[str, Any]:
    """Turn one positional array back into an object with a leapjs-playback key schema."""
    if not isinstance(values, list):
        raise TrackError(f"{where}: packed value is {type(values).__name__}, expected a list")
    if len(values) != len(schema):
        raise TrackError(f"{where}: packed frame has {len(values)} fields, schema has {len(schema)}")
    out: dict[str, Any] = {}
    for key, v in zip(schema, values, strict=True):
        if isinstance(key, str):
            out[key] = v
        elif isinstance(key, dict) and len(key) == 1:
            ((name, sub),) = key.items()
            if isinstance(sub, list) and len(sub) == 1 and isinstance(sub[0], list):
                if not isinstance(v, list):
                    raise TrackError(f"{where}: packed '{name}' is not a list")
                out[name] = [_unpack(sub[0], item, f"{where} {name}[{i}]") for i, item in enumerate(v)]
            elif isinstance(sub, list):
                out[name] = _unpack(sub, v, f"{where} {name}")
            else:
                raise TrackError(f"{where}: schema entry for '{name}' is not a list")
        else:
            raise TrackError(f"{where}: bad schema entry {key!r}")
    return out


def unpack_playback(obj: object, where: str) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The frame objects and metadata of a leapjs-playback ``{metadata, frames}`` object."""
    if not isinstance(obj, dict) or not isinstance(obj.get("frames"), list):
        raise TrackError(f"{where}: not a leapjs-playback recording (no 'frames' list)")
    meta = obj.get("metadata") or {}
    if not isinstance(meta, dict):
        raise TrackError(f"{where}: 'metadata' is not an object")
    version = meta.get("formatVersion", 1)
    frames = obj["frames"]
    if version == 2:
        if not frames or not isinstance(frames[0], list):
            raise TrackError(f"{where}: formatVersion 2 but frames[0] is not a key schema")
        schema = frames[0]
        out = [_unpack(schema, f, f"{where}: frame {i}") for i, f in enumerate(frames[1:])]
    elif version == 1:
        out = []
        for i, f in enumerate(frames):
            if isinstance(f, str):
                try:
                    f = json.loads(f)
                except json.JSONDecodeError as exc:
                    raise TrackError(f"{where}: frame {i}: not JSON ({exc.msg})") from None
            if not isinstance(f, dict):
                raise TrackError(f"{where}: frame {i}: expected an object, got {type(f).__name__}")
            out.append(f)
    else:
        raise TrackError(f"{where}: unknown leapjs-playback formatVersion {version!r} (known: 1, 2)")
    return out, dict(meta)


def _samples(frames: Iterable[tuple[str, object]]) -> list[DeviceSample]:
    parser = LeapFrameParser(strict=True)
    out: list[DeviceSample] = []
    for where, rec in frames:
        s = parser.sample(rec, where)
        if s is not None:
            out.append(s)
    return out


def leap_frames_from_json(obj: object, where: str) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Frame objects from parsed JSON: a playback object or a plain list of frames."""
    if isinstance(obj, list):
        frames = [f for f in obj if not (isinstance(f, dict) and not is_leap_frame(f) and "version" in f)]
        return frames, {}
    return unpack_playback(obj, where)


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        raise TrackError(f"{path}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise TrackError(f"{path}: not text ({exc.reason} at byte {exc.start})") from None


def read_leap_recording(path: str | Path) -> LeapRecording:
    """Read a ``.json.lz``, ``.ldj`` or ``.json`` Leap recording into DeviceSamples (TrackError if bad)."""
    path = Path(path)
    text = _read_text(path)
    stripped = text.lstrip()
    if not stripped:
        raise TrackError(f"{path}: empty file")
    if path.suffix == ".ldj" or looks_ndjson(stripped):
        return _read_ldj(path, text)
    if not stripped.startswith(("{", "[")):
        try:
            text = decompress_from_base64(text)
        except LZStringError as exc:
            raise TrackError(f"{path}: not an LZString .json.lz recording ({exc})") from None
        if not text:
            raise TrackError(f"{path}: LZString stream decodes to nothing")
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise TrackError(f"{path}: not JSON ({exc.msg} at line {exc.lineno} column {exc.colno})") from None
    frames, meta = leap_frames_from_json(obj, str(path))
    samples = _samples((f"{path}: frame {i}", f) for i, f in enumerate(frames))
    if not samples:
        raise TrackError(f"{path}: recording has no frames")
    return LeapRecording(str(path), samples, meta)


def looks_ndjson(text: str) -> bool:
    """True when the first line is a complete JSON object and more lines follow (NDJSON, not JSON)."""
    first, _, rest = text.lstrip().partition("\n")
    if not first.startswith("{") or not rest.strip():
        return False
    try:
        json.loads(first)
    except json.JSONDecodeError:
        return False
    return True


def _read_ldj(path: Path, text: str) -> LeapRecording:
    lines = text.splitlines()
    try:
        header = json.loads(lines[0])
    except json.JSONDecodeError as exc:
        raise TrackError(f"{path}:1: header is not JSON ({exc.msg})") from None
    meta: dict[str, Any] = {}
    start = 0
    if isinstance(header, dict) and not is_leap_frame(header):
        version = header.get("version")
        if version != 1:
            raise TrackError(f"{path}:1: unknown .ldj version {version!r} (known: 1)")
        meta = dict(header)
        start = 1
    recs: list[tuple[str, object]] = []
    for i, line in enumerate(lines[start:], start=start + 1):
        if not line.strip():
            continue
        where = f"{path}:{i} (frame {len(recs)})"
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as exc:
            raise TrackError(f"{where}: not JSON ({exc.msg})") from None
        if isinstance(rec, dict) and not is_leap_frame(rec) and ("event" in rec or "version" in rec):
            continue  # service messages: {"serviceVersion", "version"}, {"event": ...}
        recs.append((where, rec))
    samples = _samples(recs)
    if not samples:
        raise TrackError(f"{path}: recording has no frames")
    return LeapRecording(str(path), samples, meta)
