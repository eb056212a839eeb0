"""MCAP recording of one round: JSON messages with JSON-Schema, poses also as foxglove.FrameTransforms.

Channels (schema encoding ``jsonschema``, message encoding ``json``; :data:`CHANNELS`):

- ``/meta`` once, at log time 0: participant, round_index, task, behaviour, seed, config, versions.
- ``/hand``: HandFrame: ``t`` s, ``tracked``, ``p`` [3] m (world), ``q`` [4] wxyz (world from palm),
  ``fingers`` [11] rad (iCub joint order), ``grab``, ``pinch`` in 0..1.
- ``/robot``: ``p_world_base`` [3] m, ``q_world_base`` [4] wxyz, ``v_world_base`` [3] m/s,
  ``w_world_base`` [3] rad/s (world), ``q_arm`` rad, ``qd_arm`` rad/s, ``gripper_aperture`` m.
- ``/controller``: ``x_tilde``, ``xdot``, ``u``, ``f_ext`` [6] each (position m / rpy rad parts, or
  force N / torque N m parts), ``saturated``, ``ic_on``.
- ``/fsm``: events ``t``, ``from_state``, ``to_state``, ``reason``.
- ``/object``: the bar: ``p_world_bar`` [3] m, ``q_world_bar`` [4] wxyz, ``v_world_bar`` [3] m/s,
  ``w_world_bar`` [3] rad/s, ``holder`` ("robot", "human", "none", ...).
- ``/answers``: the questionnaire answers of the round.
- ``/tf``: ``foxglove.FrameTransforms`` (Foxglove's schema and field names, rotation as x, y, z, w)
  so the file opens in Foxglove's 3D panel.

Log and publish times are integer nanoseconds of sim time since the round's start (``round(t_s *
1e9)``). The writer closes a chunk whenever log time crosses a whole ``flush_interval_s`` (1 s)
boundary, and once right after ``/meta``, so a crashed writer loses at most the last second, and
the file content depends only on what was logged: the same inputs give the same bytes (nothing
wall-clock is written). Payloads are encoded compactly with msgspec (numpy scalars and arrays are
accepted); NaN or infinity in a payload raises :class:`RecorderError`.

:func:`read_round` reads a finished file back; :func:`salvage` rebuilds a valid, indexed file from
one whose writer died, keeping every message of every complete chunk.
"""

from __future__ import annotations

import json
import math
import os
import platform
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from importlib import metadata
from pathlib import Path
from typing import IO, Any

import msgspec
import numpy as np
from mcap import records as mcap_records
from mcap.reader import NonSeekingReader, make_reader
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"
NS_PER_S = 1_000_000_000


class RecorderError(ValueError):
    """A message that cannot be recorded (unknown channel, bad time, non-JSON payload)."""


def _vec(n: int | None, what: str) -> dict[str, Any]:
    schema: dict[str, Any] = {"type": "array", "items": {"type": "number"}, "description": what}
    if n is not None:
        schema |= {"minItems": n, "maxItems": n}
    return schema


def _object(title: str, about: str, properties: dict[str, Any], required: Sequence[str]) -> dict[str, Any]:
    return {
        "title": title,
        "description": about,
        "type": "object",
        "properties": properties,
        "required": list(required),
    }


_BOOL = {"type": "boolean"}
_STRING = {"type": "string"}
_T = {"type": "number", "description": "sim time since the round's start, s"}

_XYZ = {k: {"type": "number"} for k in "xyz"}
_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
    "description": "Timestamp of transform",
}
#: Foxglove's ``foxglove.FrameTransforms`` JSON schema (same structure and names).
FRAME_TRANSFORMS_SCHEMA = _object(
    "foxglove.FrameTransforms",
    "An array of FrameTransform messages",
    {
        "transforms": {
            "type": "array",
            "description": "Array of transforms",
            "items": _object(
                "foxglove.FrameTransform",
                "Pose of child_frame_id in parent_frame_id: translation first, then rotation",
                {
                    "timestamp": _TIME,
                    "parent_frame_id": {"type": "string", "description": "Name of the parent frame"},
                    "child_frame_id": {"type": "string", "description": "Name of the child frame"},
                    "translation": _object(
                        "foxglove.Vector3", "Child origin in the parent frame", _XYZ, ["x", "y", "z"]
                    ),
                    "rotation": _object(
                        "foxglove.Quaternion",
                        "Orientation of the child frame in the parent frame",
                        {k: {"type": "number"} for k in "xyzw"},
                        ["x", "y", "z", "w"],
                    ),
                },
                ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
            ),
        }
    },
    ["transforms"],
)

#: topic -> JSON schema (its ``title`` is the MCAP schema name).
CHANNELS: dict[str, dict[str, Any]] = {
    "/meta": _object(
        "zerog_handover.RoundMeta",
        "Round metadata, logged once at t = 0",
        {
            "participant": _STRING,
            "round_index": {"type": "integer", "minimum": 0},
            "attempt": {"type": "integer", "minimum": 1},
            "task": {"enum": ["r2h", "h2r", "collab"]},
            "behaviour": {"enum": ["rigid", "compliant"]},
            "seed": {"type": "integer"},
            "config": {"type": "object"},
            "versions": {"type": "object"},
        },
        ["participant", "round_index", "task", "behaviour", "seed", "versions"],
    ),
    "/hand": _object(
        "zerog_handover.HandFrame",
        "Participant's hand mapped into the world (z up)",
        {
            "t": _T,
            "tracked": _BOOL,
            "p": _vec(3, "palm position in the world frame, m"),
            "q": _vec(4, "palm orientation, world from palm, quaternion wxyz"),
            "fingers": _vec(11, "iCub finger joint targets, rad"),
            "grab": {"type": "number", "minimum": 0, "maximum": 1},
            "pinch": {"type": "number", "minimum": 0, "maximum": 1},
        },
        ["t", "tracked", "p", "q", "fingers"],
    ),
    "/robot": _object(
        "zerog_handover.RobotState",
        "Free-flyer base, perching arm and gripper",
        {
            "p_world_base": _vec(3, "base position, world, m"),
            "q_world_base": _vec(4, "base orientation, world from base, wxyz"),
            "v_world_base": _vec(3, "base linear velocity, world, m/s"),
            "w_world_base": _vec(3, "base angular velocity, world, rad/s"),
            "q_arm": _vec(None, "arm joint positions, rad"),
            "qd_arm": _vec(None, "arm joint velocities, rad/s"),
            "gripper_aperture": {"type": "number", "description": "finger opening, m"},
        },
        ["p_world_base", "q_world_base"],
    ),
    "/controller": _object(
        "zerog_handover.Impedance",
        "Cartesian impedance controller; 6-vectors are [position m | rpy rad] or [force N | torque N m]",
        {
            "x_tilde": _vec(6, "pose error x_d - x"),
            "xdot": _vec(6, "end-effector velocity [m/s | rpy rate rad/s]"),
            "u": _vec(6, "commanded generalised force"),
            "f_ext": _vec(6, "external wrench on the end effector"),
            "saturated": _BOOL,
            "ic_on": _BOOL,
        },
        ["x_tilde", "xdot", "u", "f_ext", "saturated", "ic_on"],
    ),
    "/fsm": _object(
        "zerog_handover.FsmEvent",
        "A state-machine transition",
        {"t": _T, "from_state": _STRING, "to_state": _STRING, "reason": _STRING},
        ["t", "from_state", "to_state"],
    ),
    "/object": _object(
        "zerog_handover.Bar",
        "The handed-over bar",
        {
            "p_world_bar": _vec(3, "bar position, world, m"),
            "q_world_bar": _vec(4, "bar orientation, world from bar, wxyz"),
            "v_world_bar": _vec(3, "bar linear velocity, world, m/s"),
            "w_world_bar": _vec(3, "bar angular velocity, world, rad/s"),
            "holder": _STRING,
        },
        ["p_world_bar", "q_world_bar"],
    ),
    "/answers": _object(
        "zerog_handover.Answers",
        "Questionnaire answers after the round",
        {
            "questionnaire": _STRING,
            "answers": {"type": "object", "additionalProperties": {"type": "integer"}},
        },
        ["answers"],
    ),
    "/tf": FRAME_TRANSFORMS_SCHEMA,
}

_META_REQUIRED = ("participant", "round_index", "task", "behaviour", "seed")

Transform = tuple[str, str, Sequence[float], Sequence[float]]


def _enc_hook(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot encode {type(obj).__name__}")


_ENCODER = msgspec.json.Encoder(enc_hook=_enc_hook)


def encode_json(payload: Any) -> bytes:
    """Compact JSON bytes (msgspec); raises ValueError/TypeError for NaN, infinity or unknown types."""
    data = _ENCODER.encode(payload)
    if b"null" in data:
        # msgspec writes NaN and infinity as null; json with allow_nan=False tells the two apart.
        json.dumps(payload, allow_nan=False, default=_enc_hook)
    return data


@cache
def _versions() -> tuple[tuple[str, str], ...]:
    def dist(name: str) -> str:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return "unknown"

    return (
        ("zerog_handover", dist("zerog-handover")),
        ("python", platform.python_version()),
        ("mcap", dist("mcap")),
        ("msgspec", dist("msgspec")),
        ("numpy", np.__version__),
    )


def versions() -> dict[str, str]:
    """Versions of the software that writes the files (deterministic on one installation)."""
    return dict(_versions())


class RoundRecorder:
    """Writes one round to ``path`` (created; an existing file is never overwritten).

    ``meta`` needs participant, round_index, task, behaviour and seed; ``versions`` is added when
    absent. ``extra_channels`` (topic -> JSON schema with a ``title``) adds channels to
    :data:`CHANNELS`. Use as a context manager, or call :meth:`close`.
    """

    def __init__(
        self,
        path: str | Path,
        meta: Mapping[str, Any],
        *,
        flush_interval_s: float = 1.0,
        extra_channels: Mapping[str, dict[str, Any]] | None = None,
    ) -> None:
        missing = [k for k in _META_REQUIRED if k not in meta]
        if missing:
            raise RecorderError(f"meta: missing {', '.join(missing)}")
        if not (math.isfinite(flush_interval_s) and flush_interval_s > 0):
            raise RecorderError(f"flush_interval_s: expected > 0, got {flush_interval_s!r}")
        channels = dict(CHANNELS)
        for topic, schema in (extra_channels or {}).items():
            if topic in channels:
                raise RecorderError(f"extra_channels: {topic} is already a standard channel")
            if not isinstance(schema.get("title"), str):
                raise RecorderError(f"extra_channels: {topic}: the schema needs a 'title' (its name)")
            channels[topic] = schema
        full_meta = {**meta, "versions": meta.get("versions", versions())}
        try:
            encode_json(full_meta)
        except (TypeError, ValueError) as exc:
            raise RecorderError(f"meta: not JSON: {exc}") from None
        # Every check is done: only now create the file (exclusively: an earlier attempt is kept).
        self.path = Path(path)
        self._interval_ns = round(flush_interval_s * NS_PER_S)
        self._file: IO[bytes] | None = open(self.path, "xb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=f"zerog-handover/{versions()['zerog_handover']}")
        self._channels: dict[str, int] = {}
        for topic, schema in channels.items():
            schema_id = self._writer.register_schema(
                name=schema["title"], encoding=SCHEMA_ENCODING, data=encode_json(schema)
            )
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding=MESSAGE_ENCODING, schema_id=schema_id
            )
        self._sequence = dict.fromkeys(self._channels, 0)
        self._pending = False
        self._next_flush_ns = self._interval_ns
        self.log("/meta", 0.0, full_meta)
        self.flush()  # schemas, channels and meta survive any later crash

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages logged so far, per topic."""
        return dict(self._sequence)

    def log(self, channel: str, t_s: float, payload: Mapping[str, Any]) -> None:
        """Log ``payload`` on ``channel`` at sim time ``t_s`` (seconds since the round's start)."""
        channel_id = self._channels.get(channel)
        if channel_id is None:
            raise RecorderError(f"unknown channel {channel!r}; known: {', '.join(self._channels)}")
        log_ns = self._log_ns(channel, t_s)
        try:
            data = encode_json(payload)
        except (TypeError, ValueError) as exc:
            raise RecorderError(f"{channel} at t={t_s} s: payload is not JSON: {exc}") from None
        if log_ns >= self._next_flush_ns:
            if self._pending:
                self._writer.flush()
            self._next_flush_ns = (log_ns // self._interval_ns + 1) * self._interval_ns
        self._sequence[channel] += 1
        self._writer.add_message(
            channel_id=channel_id,
            log_time=log_ns,
            data=data,
            publish_time=log_ns,
            sequence=self._sequence[channel],
        )
        self._pending = True

    def log_transforms(self, t_s: float, transforms: Iterable[Transform]) -> None:
        """Log poses on ``/tf``: ``(parent, child, p_xyz m, q_wxyz)`` = pose of child in parent."""
        log_ns = self._log_ns("/tf", t_s)
        stamp = {"sec": log_ns // NS_PER_S, "nsec": log_ns % NS_PER_S}
        items = []
        for parent, child, p, q in transforms:
            if len(p) != 3 or len(q) != 4:
                raise RecorderError(f"/tf {parent}->{child}: expected p_xyz[3] and q_wxyz[4]")
            items.append(
                {
                    "timestamp": stamp,
                    "parent_frame_id": parent,
                    "child_frame_id": child,
                    "translation": {"x": p[0], "y": p[1], "z": p[2]},
                    "rotation": {"x": q[1], "y": q[2], "z": q[3], "w": q[0]},
                }
            )
        self.log("/tf", t_s, {"transforms": items})

    def _log_ns(self, channel: str, t_s: float) -> int:
        if self._file is None:
            raise RecorderError(f"{self.path.name}: recorder is closed")
        if not (t_s >= 0.0 and math.isfinite(t_s)):
            raise RecorderError(f"{channel}: log time must be finite and >= 0 s, got {t_s!r}")
        return round(t_s * NS_PER_S)

    def flush(self) -> None:
        """Close the open chunk and hand it to the OS (no fsync)."""
        if self._file is not None and self._pending:
            self._writer.flush()
            self._pending = False

    def close(self) -> None:
        """Write the summary and indexes, fsync and close the file. Idempotent."""
        if self._file is None:
            return
        file, self._file = self._file, None
        try:
            self._writer.finish()
            file.flush()
            os.fsync(file.fileno())
        finally:
            file.close()

    def __enter__(self) -> RoundRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_round(path: str | Path) -> dict[str, list[tuple[float, Any]]]:
    """All messages of a finished round file: topic -> [(t_s, payload)], in the order logged."""
    path = Path(path)
    out: dict[str, list[tuple[float, Any]]] = {}
    with open(path, "rb") as f:
        try:
            for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
                out.setdefault(channel.topic, []).append(
                    (message.log_time / NS_PER_S, msgspec.json.decode(message.data))
                )
        except Exception as exc:  # mcap raises several types for truncated files
            raise RecorderError(
                f"{path.name}: not a complete MCAP file ({type(exc).__name__}: {exc}); try salvage()"
            ) from exc
    return out


@dataclass(frozen=True)
class SalvageReport:
    """What :func:`salvage` recovered: messages per topic and the last log time (s, sim time)."""

    src: Path
    dst: Path
    messages: dict[str, int] = field(default_factory=dict)
    last_log_time_s: float | None = None
    complete: bool = False  # the source had its footer: nothing was lost
    stopped_by: str | None = None  # why reading stopped early (the first damaged record)

    @property
    def total(self) -> int:
        return sum(self.messages.values())


def salvage(src: str | Path, dst: str | Path) -> SalvageReport:
    """Copy every message of every complete chunk of ``src`` into a new valid, indexed ``dst``.

    ``src`` is only read; ``dst`` must not exist. Schemas, channels and message times, sequences
    and bytes are kept; reading stops at the first truncated or corrupt record.
    """
    src, dst = Path(src), Path(dst)
    if dst.resolve() == src.resolve():
        raise RecorderError(f"salvage: destination {dst} is the source")
    library = "zerog-handover salvage"
    profile = ""
    with open(src, "rb") as f:
        try:
            header = next(StreamReader(f).records)
            if isinstance(header, mcap_records.Header):
                profile, library = header.profile, header.library
        except Exception as exc:
            raise RecorderError(f"salvage: {src.name} is not an MCAP file ({exc})") from None

    counts: dict[str, int] = {}
    last_ns: int | None = None
    stopped_by: str | None = None
    complete = False
    with open(src, "rb") as fin, open(dst, "xb") as fout:
        writer = Writer(fout, compression=CompressionType.ZSTD)
        writer.start(profile=profile, library=library)
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        try:
            for schema, channel, message in NonSeekingReader(fin, validate_crcs=True).iter_messages(
                log_time_order=False
            ):
                if channel.id not in channel_ids:
                    schema_id = 0
                    if schema is not None:
                        if schema.id not in schema_ids:
                            schema_ids[schema.id] = writer.register_schema(
                                name=schema.name, encoding=schema.encoding, data=schema.data
                            )
                        schema_id = schema_ids[schema.id]
                    channel_ids[channel.id] = writer.register_channel(
                        topic=channel.topic,
                        message_encoding=channel.message_encoding,
                        schema_id=schema_id,
                        metadata=dict(channel.metadata),
                    )
                writer.add_message(
                    channel_id=channel_ids[channel.id],
                    log_time=message.log_time,
                    data=message.data,
                    publish_time=message.publish_time,
                    sequence=message.sequence,
                )
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                last_ns = message.log_time if last_ns is None else max(last_ns, message.log_time)
            complete = True
        except Exception as exc:  # EndOfFile, struct/zstd/CRC errors: the damaged tail
            stopped_by = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
        writer.finish()
        fout.flush()
        os.fsync(fout.fileno())
    return SalvageReport(
        src=src,
        dst=dst,
        messages=counts,
        last_log_time_s=None if last_ns is None else last_ns / NS_PER_S,
        complete=complete,
        stopped_by=stopped_by,
    )
