"""MCAP recording of one round: JSON messages with JSON-Schema, poses also as foxglove.FrameTransforms.

Channels (schema encoding ``jsonschema``, message encoding ``json``; :data:`CHANNELS`): each one's
messages are a Struct of :mod:`study.messages` (the one schema), and its JSON Schema is generated from
that Struct: ``/meta`` (RoundMeta, once at log time 0), ``/hand`` (HandSample), ``/robot``
(RobotSample), ``/controller`` (Impedance), ``/fsm`` (FsmEvent), ``/object`` (Bar), ``/answers``
(Answers, added after the round by :func:`embed_answers`); Foxglove's types are stored with Foxglove's
own schemas (vendored, ``study/foxglove_schemas/``) so the file opens in Foxglove's 3D panel: ``/tf``
(``foxglove.FrameTransforms``, rotation as x, y, z, w), ``/scene`` (``foxglove.SceneUpdate``: the
scene's geometry, once) and ``/scene/signal`` (the signal light, at each change).

Log and publish times are integer nanoseconds of sim time since the round's start (``round(t_s *
1e9)``). The writer closes a chunk whenever log time crosses a whole ``flush_interval_s`` (1 s)
boundary, and once right after ``/meta``, so a crashed writer loses at most the last second, and
the file content depends only on what was logged: the same inputs give the same bytes (nothing
wall-clock is written). Payloads are encoded compactly with msgspec (numpy scalars and arrays are
accepted); NaN or infinity in a payload raises :class:`RecorderError`.

:func:`read_round` reads a finished file back; :func:`salvage` rebuilds a valid, indexed file from
one whose writer died, keeping every message of every complete chunk. Both read the file front to
back once and inflate chunks within a :class:`~study.mcapchunks.ChunkLimit` (a crafted chunk that
would inflate to GBs is refused at once, naming its byte offset); an empty file (the writer was
killed before its first write) is said to be one. :func:`embed_answers` adds a round's answers to
its finished file, atomically (its data section copied beside it with one chunk more, then renamed
over it).
"""

from __future__ import annotations

import json
import math
import os
import platform
import struct
import zlib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from importlib import metadata
from pathlib import Path
from typing import IO, Any

import msgspec
import numpy as np
import zstandard
from mcap import records as mcap_records
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer

from study import messages
from study.configfile import field_problem
from study.mcapchunks import (
    DEFAULT_LIMIT,
    EMPTY_FILE,
    ChunkLimit,
    ChunkRefused,
    empty_file_problem,
    inflate,
)

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"
NS_PER_S = 1_000_000_000
#: Decimals of the ``/tf`` positions (m: 0.1 um) and quaternion components (RoundRecorder.log_transforms).
TF_DECIMALS_M = 7
TF_DECIMALS_Q = 8


class RecorderError(ValueError):
    """A message that cannot be recorded (unknown channel, bad time, non-JSON payload)."""


#: Foxglove's ``foxglove.FrameTransforms`` JSON schema, vendored unchanged (``study/foxglove_schemas/``);
#: payloads are :class:`study.messages.FrameTransforms`.
FRAME_TRANSFORMS_SCHEMA = messages.foxglove_schema("FrameTransforms")

#: topic -> JSON schema (its ``title`` is the MCAP schema name), generated from :mod:`study.messages`.
CHANNELS: dict[str, dict[str, Any]] = {topic: messages.json_schema(topic) for topic in messages.CHANNEL_TYPES}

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
        json.dumps(msgspec.to_builtins(payload, enc_hook=_enc_hook), allow_nan=False, default=_enc_hook)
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

    ``meta`` is a :class:`~study.messages.RoundMeta` (or a mapping of its fields, checked against it);
    ``versions`` is added when empty. ``extra_channels`` (topic -> JSON schema with a ``title``) adds
    channels to :data:`CHANNELS`. Use as a context manager, or call :meth:`close`.
    """

    def __init__(
        self,
        path: str | Path,
        meta: messages.RoundMeta | Mapping[str, Any],
        *,
        flush_interval_s: float = 1.0,
        extra_channels: Mapping[str, dict[str, Any]] | None = None,
    ) -> None:
        if not isinstance(meta, messages.RoundMeta):
            try:
                meta = msgspec.convert(dict(meta), messages.RoundMeta)
            except msgspec.ValidationError as exc:
                field, why = field_problem(exc, messages.RoundMeta)
                raise RecorderError(f"meta: {field}: {why}") from None
        if not (math.isfinite(flush_interval_s) and flush_interval_s > 0):
            raise RecorderError(f"flush_interval_s: expected > 0, got {flush_interval_s!r}")
        channels = dict(CHANNELS)
        for topic, schema in (extra_channels or {}).items():
            if topic in channels:
                raise RecorderError(f"extra_channels: {topic} is already a standard channel")
            if not isinstance(schema.get("title"), str):
                raise RecorderError(f"extra_channels: {topic}: the schema needs a 'title' (its name)")
            channels[topic] = schema
        full_meta = meta if meta.versions else msgspec.structs.replace(meta, versions=versions())
        try:
            encode_json(full_meta)
        except (TypeError, ValueError) as exc:
            raise RecorderError(f"meta: not JSON: {exc}") from None
        # Every check is done: only now create the file (exclusively: an earlier attempt is kept).
        self.path = Path(path)
        self._interval_ns = round(flush_interval_s * NS_PER_S)
        self._file: IO[bytes] | None = open(self.path, "xb")  # noqa: SIM115 - closed in close()
        # the data section's CRC lets embed_answers copy it without decoding it (and still catch damage)
        self._writer = Writer(self._file, compression=CompressionType.ZSTD, enable_data_crcs=True)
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
        self._last_ns = 0
        self.log("/meta", 0.0, full_meta)
        self.flush()  # schemas, channels and meta survive any later crash

    @property
    def flushed_s(self) -> float:
        """Sim time (s) before which every logged message is in a closed chunk handed to the OS (it
        survives a kill of the process): the writer closes a chunk when the first message at or after
        a whole ``flush_interval_s`` boundary is logged."""
        return (self._last_ns // self._interval_ns) * self._interval_ns / NS_PER_S

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages logged so far, per topic."""
        return dict(self._sequence)

    def log(self, channel: str, t_s: float, payload: msgspec.Struct | Mapping[str, Any]) -> None:
        """Log ``payload`` (its channel's :mod:`study.messages` Struct) on ``channel`` at sim time
        ``t_s`` (seconds since the round's start)."""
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
        self._last_ns = max(self._last_ns, log_ns)
        self._writer.add_message(
            channel_id=channel_id,
            log_time=log_ns,
            data=data,
            publish_time=log_ns,
            sequence=self._sequence[channel],
        )
        self._pending = True

    def log_transforms(self, t_s: float, transforms: Iterable[Transform]) -> None:
        """Log poses on ``/tf``: ``(parent, child, p_xyz m, q_wxyz)`` = pose of child in parent.

        ``/tf`` is what Foxglove and the review page draw: positions are rounded to ``TF_DECIMALS_M``
        decimals (0.1 um) and quaternion components to ``TF_DECIMALS_Q`` (1e-8), which makes the
        file a quarter smaller (bench/bench_foxglove.py); full-precision poses are in ``/robot``,
        ``/object`` and ``/hand``."""
        parents, children, ps, qs = [], [], [], []
        for parent, child, p, q in transforms:
            if len(p) != 3 or len(q) != 4:
                raise RecorderError(f"/tf {parent}->{child}: expected p_xyz[3] and q_wxyz[4]")
            parents.append(parent)
            children.append(child)
            ps.append(p)
            qs.append(q)
        n = len(children)
        p_all, q_all = np.array(ps, float).reshape(n, 3), np.array(qs, float).reshape(n, 4)
        self._log_tf(t_s, parents, children, p_all, q_all)

    def log_frames(
        self, t_s: float, parent: str, children: Sequence[str], p_xyz: np.ndarray, q_wxyz: np.ndarray
    ) -> None:
        """:meth:`log_transforms` for frames of one ``parent``: positions (N, 3) m and wxyz orientations
        (N, 4) of ``children`` (N names) in it, as arrays (rounded in one numpy call each: on an exact
        decimal tie numpy's rounding may take the other neighbour than Python's ``round``)."""
        p, q = np.asarray(p_xyz, float), np.asarray(q_wxyz, float)
        n = len(children)
        if p.shape != (n, 3) or q.shape != (n, 4):
            raise RecorderError(f"/tf {parent}: expected p_xyz ({n}, 3) and q_wxyz ({n}, 4)")
        self._log_tf(t_s, [parent] * n, children, p, q)

    def _log_tf(
        self, t_s: float, parents: Sequence[str], children: Sequence[str], p: np.ndarray, q: np.ndarray
    ) -> None:
        log_ns = self._log_ns("/tf", t_s)
        stamp = messages.Time(sec=log_ns // NS_PER_S, nsec=log_ns % NS_PER_S)
        ps = np.round(p, TF_DECIMALS_M).tolist()
        qs = np.round(q[:, (1, 2, 3, 0)], TF_DECIMALS_Q).tolist()  # Foxglove's x, y, z, w
        tf, v3, quat = messages.FrameTransform, messages.Vector3, messages.Quaternion
        rows = zip(parents, children, ps, qs, strict=True)
        items = [tf(stamp, a, b, v3(*pp), quat(*qq)) for a, b, pp, qq in rows]
        self.log("/tf", t_s, messages.FrameTransforms(items))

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


def read_round(path: str | Path, limit: ChunkLimit = DEFAULT_LIMIT) -> dict[str, list[tuple[float, Any]]]:
    """All messages of a finished round file: topic -> [(t_s, payload)], in the order logged.

    RecorderError (one line naming the file) for an empty, truncated or damaged file, or for a
    chunk that would inflate beyond ``limit`` (:mod:`study.mcapchunks`).
    """
    path = Path(path)
    out: dict[str, list[tuple[float, Any]]] = {}
    with open(path, "rb") as f:
        empty = empty_file_problem(path, os.fstat(f.fileno()).st_size)
        if empty:
            raise RecorderError(empty)
        try:
            for _schema, channel, message in _stream_messages(f, limit):
                out.setdefault(channel.topic, []).append(
                    (message.log_time / NS_PER_S, msgspec.json.decode(message.data))
                )
        except ChunkRefused as exc:
            raise RecorderError(f"{path.name}: {exc}") from None
        except Exception as exc:  # mcap raises several types for truncated files
            raise RecorderError(
                f"{path.name}: not a complete MCAP file ({_why(exc)}); try salvage()"
            ) from exc
    return out


def _why(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__


def _stream_messages(
    f: IO[bytes],
    limit: ChunkLimit,
    refused: list[str] | None = None,
    chunk_end: Callable[[], None] | None = None,
) -> Iterator[tuple[mcap_records.Schema | None, mcap_records.Channel, mcap_records.Message]]:
    """(schema, channel, message) of every message of the stream ``f`` in file order, reading it
    front to back once (like mcap's ``NonSeekingReader``, CRCs checked), every chunk inflated
    through :func:`study.mcapchunks.inflate`. Returns at the footer; raises at the first damaged
    record. A chunk beyond ``limit`` raises :class:`ChunkRefused`, or, with ``refused`` given, is
    skipped (its framing is intact) and its reason appended there. ``chunk_end`` is called after the
    last message of each chunk (a copy that keeps the file's chunk layout)."""
    size = os.fstat(f.fileno()).st_size
    stream = StreamReader(f, emit_chunks=True, validate_crcs=True, record_size_limit=max(size, 1))
    records = stream.records
    schemas: dict[int, mcap_records.Schema] = {}
    channels: dict[int, mcap_records.Channel] = {}

    def unpack(
        record: Any,
    ) -> Iterator[tuple[mcap_records.Schema | None, mcap_records.Channel, mcap_records.Message]]:
        if isinstance(record, mcap_records.Schema):
            schemas[record.id] = record
        elif isinstance(record, mcap_records.Channel):
            channels[record.id] = record
        elif isinstance(record, mcap_records.Message):
            channel = channels.get(record.channel_id)
            if channel is None:
                raise RecorderError(f"a message on channel {record.channel_id}, which was never defined")
            yield schemas.get(channel.schema_id), channel, record

    while True:
        offset = f.tell()  # the stream reader reads exactly the bytes of each record
        try:
            record = next(records)
        except StopIteration:
            return
        if not isinstance(record, mcap_records.Chunk):
            yield from unpack(record)
            continue
        try:
            data = inflate(record.compression, record.data, record.uncompressed_size, limit, offset)
        except ChunkRefused as exc:
            if refused is None:
                raise
            refused.append(str(exc))
            continue
        plain = mcap_records.Chunk(
            compression="",
            data=data,
            message_start_time=record.message_start_time,
            message_end_time=record.message_end_time,
            uncompressed_crc=record.uncompressed_crc,
            uncompressed_size=len(data),
        )
        for inner in breakup_chunk(plain, validate_crc=True):
            yield from unpack(inner)
        if chunk_end is not None:
            chunk_end()


@dataclass(frozen=True)
class SalvageReport:
    """What :func:`salvage` recovered: messages per topic and the last log time (s, sim time).

    ``refused``: the chunks skipped because they would inflate beyond the limit (one line each,
    naming the byte offset); the chunks after them were read."""

    src: Path
    dst: Path
    messages: dict[str, int] = field(default_factory=dict)
    last_log_time_s: float | None = None
    complete: bool = False  # the source had its footer: nothing was lost
    stopped_by: str | None = None  # why reading stopped early (the first damaged record)
    refused: tuple[str, ...] = ()

    @property
    def total(self) -> int:
        return sum(self.messages.values())


def salvage(src: str | Path, dst: str | Path, limit: ChunkLimit = DEFAULT_LIMIT) -> SalvageReport:
    """Copy every message of every complete chunk of ``src`` into a new valid, indexed ``dst``.

    ``src`` is only read; ``dst`` must not exist. Schemas, channels and message times, sequences
    and bytes are kept; reading stops at the first truncated or corrupt record. A chunk that would
    inflate beyond ``limit`` (:mod:`study.mcapchunks`) is skipped and listed in the report's
    ``refused``. An empty source raises RecorderError (``<name>: empty file (...)``), before
    ``dst`` is created.
    """
    src, dst = Path(src), Path(dst)
    if dst.resolve() == src.resolve():
        raise RecorderError(f"salvage: destination {dst} is the source")
    library = "zerog-handover salvage"
    profile = ""
    with open(src, "rb") as f:
        empty = empty_file_problem(src, os.fstat(f.fileno()).st_size)
        if empty:
            raise RecorderError(empty)
        try:
            header = next(StreamReader(f).records)
            if isinstance(header, mcap_records.Header):
                profile, library = header.profile, header.library
        except Exception as exc:
            raise RecorderError(f"salvage: {src.name} is not an MCAP file ({_why(exc)})") from None

    counts: dict[str, int] = {}
    last_ns: int | None = None
    stopped_by: str | None = None
    complete = False
    refused: list[str] = []
    with open(src, "rb") as fin, open(dst, "xb") as fout:
        writer = Writer(fout, compression=CompressionType.ZSTD)
        writer.start(profile=profile, library=library)
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        try:
            for schema, channel, message in _stream_messages(fin, limit, refused):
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
            complete = not refused
        except Exception as exc:  # EndOfFile, struct/zstd/CRC errors: the damaged tail
            stopped_by = _why(exc)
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
        refused=tuple(f"{src.name}: {r}" for r in refused),
    )


@dataclass(frozen=True)
class EmbedReport:
    """What :func:`embed_answers` did: ``written`` False when the file already held these answers."""

    path: Path
    written: bool
    log_time_s: float
    messages: int


def _summary(f: IO[bytes]) -> tuple[mcap_records.Header, Any]:
    """The header and summary of a complete round file (no chunk is inflated: the summary section's
    records stand outside the chunks). RecorderError when there is no summary (the writer died)."""
    size = os.fstat(f.fileno()).st_size
    reader = SeekingReader(f, validate_crcs=True, record_size_limit=max(size, 1))
    summary = reader.get_summary()
    if summary is None or summary.statistics is None:
        raise RecorderError("no summary (the writer died): salvage it first")
    return reader.get_header(), summary


def _answers_messages(f: IO[bytes], summary: Any, limit: ChunkLimit) -> list[Any]:
    """The ``/answers`` payloads (decoded JSON) of a complete file, in file order: only the chunks
    that the summary's chunk index says hold them are read, each inflated within ``limit``."""
    ids = {c.id for c in summary.channels.values() if c.topic == "/answers"}
    if not ids:
        return []
    size = os.fstat(f.fileno()).st_size
    out = []
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        if not ids & set(ci.message_index_offsets):
            continue
        f.seek(ci.chunk_start_offset)
        record = next(
            StreamReader(
                f, skip_magic=True, emit_chunks=True, validate_crcs=True, record_size_limit=max(size, 1)
            ).records
        )
        if not isinstance(record, mcap_records.Chunk):
            raise RecorderError(
                f"the chunk index points at a {type(record).__name__} (byte {ci.chunk_start_offset})"
            )
        data = inflate(
            record.compression, record.data, record.uncompressed_size, limit, ci.chunk_start_offset
        )
        plain = mcap_records.Chunk(
            compression="",
            data=data,
            message_start_time=record.message_start_time,
            message_end_time=record.message_end_time,
            uncompressed_crc=record.uncompressed_crc,
            uncompressed_size=len(data),
        )
        for inner in breakup_chunk(plain, validate_crc=True):
            if isinstance(inner, mcap_records.Message) and inner.channel_id in ids:
                out.append(msgspec.json.decode(inner.data))
    return out


class _NoDataCrc(Exception):
    """The file has no data-section CRC (recorded before it had one): only a full rewrite checks it."""


_FOOTER_LEN = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, summary_crc
_DATA_END_LEN = 1 + 8 + 4  # opcode, length, data_section_crc


def _append_answers(
    f: IO[bytes], out: IO[bytes], summary: Any, data: bytes, log_ns: int, channel_id: int
) -> int:
    """Write to ``out`` the complete file ``f`` (no ``/answers`` message yet, its channel registered)
    with ``data`` on that channel at ``log_ns``: the data section is copied byte for byte (its chunks and
    their offsets stay as they are), then one chunk with the answers and its message index, and a new
    summary (the old one's records, the statistics counting the message, one more chunk index), as
    mcap's Writer lays them out. Nothing is decoded or re-encoded; the copy is checked against the
    file's data-section CRC and its summary against the footer's (RecorderError on a mismatch;
    ``_NoDataCrc`` for a file without one). Returns the file's message count."""
    size = os.fstat(f.fileno()).st_size
    footer_at = size - _FOOTER_LEN - len(MCAP0_MAGIC)
    f.seek(footer_at)
    footer = f.read(_FOOTER_LEN)
    opcode, length, summary_start, offsets_at, old_summary_crc = struct.unpack("<BQQQI", footer)
    if opcode != Opcode.FOOTER or length != _FOOTER_LEN - 9 or not _DATA_END_LEN <= summary_start < footer_at:
        raise RecorderError("the footer is not where a complete file has it")
    f.seek(summary_start)
    old_summary = f.read(footer_at - summary_start)
    if old_summary_crc and old_summary_crc != zlib.crc32(footer[: _FOOTER_LEN - 4], zlib.crc32(old_summary)):
        raise RecorderError("its summary does not match its CRC")
    data_end = summary_start - _DATA_END_LEN
    f.seek(data_end)
    opcode, length, data_crc = struct.unpack("<BQI", f.read(_DATA_END_LEN))
    if opcode != Opcode.DATA_END or length != 4:
        raise RecorderError(f"no data-end record before the summary (byte {data_end})")
    if not data_crc:
        raise _NoDataCrc
    f.seek(0)
    left, crc = data_end, 0
    while left > 0:
        block = f.read(min(left, 1 << 20))
        if not block:
            raise RecorderError("the file ended inside its data section")
        out.write(block)
        crc = zlib.crc32(block, crc)
        left -= len(block)
    if crc != data_crc:
        raise RecorderError("its data section does not match its CRC")

    def record(r: Any) -> bytes:
        b = RecordBuilder()
        r.write(b)
        return b.end()

    plain = record(mcap_records.Message(channel_id, log_ns, data, log_ns, 1))
    packed = zstandard.compress(plain)
    chunk = record(mcap_records.Chunk("zstd", packed, log_ns, log_ns, zlib.crc32(plain), len(plain)))
    index = record(mcap_records.MessageIndex(channel_id, [(log_ns, 0)]))  # the message at the chunk's start
    out.write(chunk)
    out.write(index)
    tail = chunk + index
    out.write(record(mcap_records.DataEnd(zlib.crc32(tail, crc))))
    st = summary.statistics
    counts = dict(st.channel_message_counts)
    counts[channel_id] = counts.get(channel_id, 0) + 1
    stats = mcap_records.Statistics(
        attachment_count=st.attachment_count, channel_count=st.channel_count,
        channel_message_counts=counts, chunk_count=st.chunk_count + 1, message_count=st.message_count + 1,
        message_end_time=max(st.message_end_time, log_ns),
        message_start_time=min(st.message_start_time, log_ns),
        metadata_count=st.metadata_count, schema_count=st.schema_count,
    )  # fmt: skip
    new_index = mcap_records.ChunkIndex(
        chunk_length=len(chunk), chunk_start_offset=data_end, compression="zstd", compressed_size=len(packed),
        message_end_time=log_ns, message_index_length=len(index),
        message_index_offsets={channel_id: data_end + len(chunk)}, message_start_time=log_ns,
        uncompressed_size=len(plain),
    )  # fmt: skip
    start = data_end + len(tail) + _DATA_END_LEN
    groups: list[tuple[int, list[Any]]] = [
        (Opcode.SCHEMA, [summary.schemas[k] for k in sorted(summary.schemas)]),
        (Opcode.CHANNEL, [summary.channels[k] for k in sorted(summary.channels)]),
        (Opcode.STATISTICS, [stats]),
        (Opcode.CHUNK_INDEX, [*summary.chunk_indexes, new_index]),
        (Opcode.ATTACHMENT_INDEX, list(summary.attachment_indexes)),
        (Opcode.METADATA_INDEX, list(summary.metadata_indexes)),
    ]
    body, offsets = b"", b""
    for op, records in groups:
        group = b"".join(record(r) for r in records)
        offsets += record(mcap_records.SummaryOffset(op, start + len(body), len(group)))
        body += group
    section = body + offsets
    offsets_start = start + len(body)
    summary_crc = zlib.crc32(
        struct.pack("<BQQQ", Opcode.FOOTER, 20, start, offsets_start), zlib.crc32(section)
    )
    out.write(section)
    out.write(record(mcap_records.Footer(start, offsets_start, summary_crc)))
    out.write(MCAP0_MAGIC)
    return stats.message_count


def _rewrite_with_answers(
    f: IO[bytes], tmp: Path, header: Any, summary: Any, data: bytes, last_ns: int, limit: ChunkLimit
) -> int:
    """Write ``tmp``: every schema, channel and message of ``f`` but its ``/answers``, chunk by chunk as
    the recorder closed them, then ``data`` on ``/answers`` at ``last_ns`` in a chunk of its own (a file
    that held other answers, or one from before the channel existed). Returns the messages copied."""
    with open(tmp, "wb") as out:
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start(profile=header.profile, library=header.library)
        schema_ids = {
            sid: writer.register_schema(name=s.name, encoding=s.encoding, data=s.data)
            for sid, s in sorted(summary.schemas.items())
        }
        channel_ids = {}
        answers_channel = None
        for cid, c in sorted(summary.channels.items()):
            channel_ids[cid] = writer.register_channel(
                topic=c.topic,
                message_encoding=c.message_encoding,
                schema_id=schema_ids.get(c.schema_id, 0),
                metadata=dict(c.metadata),
            )
            if c.topic == "/answers":
                answers_channel = channel_ids[cid]
        if answers_channel is None:  # a file from before the channel existed: add it
            sid = writer.register_schema(
                name=CHANNELS["/answers"]["title"],
                encoding=SCHEMA_ENCODING,
                data=encode_json(CHANNELS["/answers"]),
            )
            answers_channel = writer.register_channel(
                topic="/answers", message_encoding=MESSAGE_ENCODING, schema_id=sid
            )
        n = 0
        f.seek(0)
        # the recorder's chunks (one second of log time each) are kept: a chunk closes where one did
        for _s, channel, m in _stream_messages(f, limit, chunk_end=writer.flush):
            if channel.topic == "/answers":
                continue
            writer.add_message(
                channel_id=channel_ids[channel.id],
                log_time=m.log_time,
                data=m.data,
                publish_time=m.publish_time,
                sequence=m.sequence,
            )
            n += 1
        writer.add_message(
            channel_id=answers_channel, log_time=last_ns, data=data, publish_time=last_ns, sequence=1
        )
        writer.finish()
        out.flush()
        os.fsync(out.fileno())
        return n


def embed_answers(
    path: str | Path, answers: messages.Answers, limit: ChunkLimit = DEFAULT_LIMIT
) -> EmbedReport:
    """Put ``answers`` on the ``/answers`` channel of the finished round file ``path``, atomically.

    The file is rewritten beside itself (``.<name>.answers.tmp``) as it was, then the answers at the
    round's last log time in a chunk of their own: the first answers append (:func:`_append_answers`:
    the data section copied byte for byte, 4 ms for a 30 s round against 73 ms re-encoding its 6,700
    messages), other answers replace earlier ones (every message but those copied, chunk by chunk as
    the recorder closed them); the copy is fsynced and renamed over the original, and the folder
    fsynced: a crash at any moment leaves either the old file or the new one, whole. A
    file that already holds exactly these answers is left alone (idempotent); earlier ``/answers``
    messages are replaced (answers.jsonl, the source of truth, gave these). Only complete files (with
    their summary) are taken: RecorderError otherwise, before anything is written. Every chunk read is
    inflated within ``limit`` (:mod:`study.mcapchunks`); the check for answers already there reads
    only the chunks that hold ``/answers``.
    """
    path = Path(path)
    try:
        data = encode_json(answers)
    except (TypeError, ValueError) as exc:
        raise RecorderError(f"{path.name}: answers are not JSON: {exc}") from None
    wanted = msgspec.json.decode(data)
    tmp = path.with_name(f".{path.name}.answers.tmp")
    with open(path, "rb") as f:
        try:
            if os.fstat(f.fileno()).st_size == 0:
                raise RecorderError(EMPTY_FILE)
            header, summary = _summary(f)
            stats = summary.statistics
            last_ns = stats.message_end_time
            old = _answers_messages(f, summary, limit)
            if old == [wanted]:
                tmp.unlink(missing_ok=True)  # a copy a crash left behind
                return EmbedReport(path, False, last_ns / NS_PER_S, stats.message_count)
            cid = next((c.id for c in summary.channels.values() if c.topic == "/answers"), None)
            n = -1
            if not old and cid is not None:  # the usual case: copy the file (CRC-checked), add one chunk
                try:
                    with open(tmp, "wb") as out:
                        n = _append_answers(f, out, summary, data, last_ns, cid) - 1
                        out.flush()
                        os.fsync(out.fileno())
                except _NoDataCrc:
                    n = -1
            if n < 0:
                n = _rewrite_with_answers(f, tmp, header, summary, data, last_ns, limit)
        except RecorderError as exc:
            tmp.unlink(missing_ok=True)
            raise RecorderError(f"{path.name}: {exc}") from None
        except ChunkRefused as exc:
            tmp.unlink(missing_ok=True)
            raise RecorderError(f"{path.name}: {exc}") from None
        except Exception as exc:  # mcap raises several types for damaged files
            tmp.unlink(missing_ok=True)
            raise RecorderError(f"{path.name}: cannot add the answers ({type(exc).__name__}: {exc})") from exc
    os.replace(tmp, path)
    dfd = os.open(path.parent, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)
    return EmbedReport(path, True, last_ns / NS_PER_S, n + 1)
