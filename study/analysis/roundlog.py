"""Read what the objective metrics need from one round's MCAP file, tolerating damage.

The file is read once, front to back, never seeking, like mcap's ``NonSeekingReader`` (the reading
:func:`study.recorder.salvage` uses): a file whose writer died (no footer, a truncated chunk) still
yields every message of every complete chunk; reading stops at the first damaged record (a short
read, a bad chunk or data-section CRC, a chunk that does not decompress) and
:attr:`RoundLog.problem` says why. The file is opened read-only and never changed.

:class:`McapScan` is that reading as a small ``struct``-based parser of the MCAP record framing
(opcode, length, body; chunks decompressed with zstd or lz4), about ten times faster than mcap's
pure-Python record classes, and skips the payloads of unwanted topics undecoded. The tests check
it against ``NonSeekingReader`` message for message, on complete and on truncated files.

Only the topics the metrics use are decoded: ``/meta``, ``/fsm``, ``/hand`` (time, tracked, palm
position), ``/controller`` (x_tilde, f_ext, ic_on) and ``/object`` (holder). Times are the MCAP log
times (s since the round's start), which the recorder sets equal to each message's sim time.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import msgspec
import numpy as np
from numpy.typing import NDArray

from study.recorder import NS_PER_S

MAGIC = b"\x89MCAP0\r\n"
_OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_DATA_END, _OP_FOOTER = 0x04, 0x05, 0x06, 0x0F, 0x02
_RECORD_LIMIT = 1 << 32


class McapDamage(Exception):
    """The stream ends or breaks before the data section is complete."""


def _read_exact(f: IO[bytes], n: int, what: str) -> bytes:
    data = f.read(n)
    if len(data) != n:
        raise McapDamage(f"file ends inside {what} ({len(data)} of {n} bytes)")
    return data


def _string(buf: bytes | memoryview, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    return bytes(buf[pos + 4 : pos + 4 + n]).decode("utf-8"), pos + 4 + n


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        out: bytes = lz4.frame.decompress(data)
        return out
    raise McapDamage(f"unsupported chunk compression {compression!r}")


class McapScan:
    """Iterate (topic, log_time ns, payload) over every message of an MCAP stream in file order,
    for ``topics`` (None: all), reading front to back once.

    Iteration ends at the footer (and its closing magic); it raises :class:`McapDamage` (or a
    decompression error) at the first damaged record. ``data_complete`` turns True once the data
    section's end (the DataEnd record, its CRC checked when set) was read: every message is then
    in hand even if the summary after it is damaged.
    """

    def __init__(self, f: IO[bytes], topics: Collection[str] | None = None) -> None:
        self._f = f
        self._topics = None if topics is None else set(topics)
        self._channels: dict[int, str] = {}
        self._wanted: set[int] = set()
        self.data_complete = False

    def _channel(self, body: bytes | memoryview, pos: int) -> None:
        (cid,) = struct.unpack_from("<H", body, pos)
        topic, _ = _string(body, pos + 4)
        self._channels[cid] = topic
        if self._topics is None or topic in self._topics:
            self._wanted.add(cid)

    def __iter__(self) -> Iterator[tuple[str, int, memoryview]]:
        f = self._f
        head = f.read(8)
        if head != MAGIC:
            raise McapDamage(
                "not an MCAP file (bad magic)" if len(head) == 8 else "file ends inside the magic"
            )
        crc = zlib.crc32(head)
        offset = 8
        while True:
            prefix = _read_exact(f, 9, f"the record at byte {offset}")
            opcode, length = prefix[0], struct.unpack_from("<Q", prefix, 1)[0]
            if length > _RECORD_LIMIT:
                raise McapDamage(f"record at byte {offset} claims {length} bytes")
            body = _read_exact(f, length, f"record 0x{opcode:02x} at byte {offset}")
            where = f"byte {offset}"
            offset += 9 + length
            if self.data_complete:  # the summary section: checked for integrity only
                if opcode == _OP_FOOTER:
                    if f.read(8) != MAGIC:
                        raise McapDamage("the closing magic after the footer is missing")
                    return
                continue
            if opcode == _OP_DATA_END:
                (expected,) = struct.unpack_from("<I", body, 0)
                if expected and expected != crc:
                    raise McapDamage(f"data section CRC mismatch (0x{expected:08x} != 0x{crc:08x})")
                self.data_complete = True
                continue
            if opcode == _OP_FOOTER:
                raise McapDamage(f"footer at {where} before the end of the data section")
            crc = zlib.crc32(body, zlib.crc32(prefix, crc))
            if opcode == _OP_CHANNEL:
                self._channel(body, 0)
            elif opcode == _OP_MESSAGE:
                cid, log_ns = struct.unpack_from("<H4xQ", body, 0)
                if cid in self._wanted:
                    yield self._channels[cid], log_ns, memoryview(body)[22:]
            elif opcode == _OP_CHUNK:
                yield from self._chunk(body, where)

    def _chunk(self, body: bytes, where: str) -> Iterator[tuple[str, int, memoryview]]:
        size, chunk_crc = struct.unpack_from("<QI", body, 16)
        compression, pos = _string(body, 28)
        (n,) = struct.unpack_from("<Q", body, pos)
        data = _decompress(compression, body[pos + 8 : pos + 8 + n], size)
        if chunk_crc and zlib.crc32(data) != chunk_crc:
            raise McapDamage(f"chunk at {where}: CRC mismatch")
        view = memoryview(data)
        i, end = 0, len(data)
        while i < end:
            op, rec_len = data[i], struct.unpack_from("<Q", data, i + 1)[0]
            j = i + 9
            if j + rec_len > end:
                raise McapDamage(f"chunk at {where}: a record overruns the chunk")
            if op == _OP_MESSAGE:
                cid, log_ns = struct.unpack_from("<H4xQ", data, j)
                if cid in self._wanted:
                    yield self._channels[cid], log_ns, view[j + 22 : j + rec_len]
            elif op == _OP_CHANNEL:
                self._channel(data, j)
            i = j + rec_len


TOPICS = ("/meta", "/fsm", "/hand", "/controller", "/object")


class _Fsm(msgspec.Struct):
    to_state: str
    from_state: str = ""
    reason: str = ""


class _Hand(msgspec.Struct):
    p: tuple[float, float, float]
    tracked: bool = True


class _Controller(msgspec.Struct):
    x_tilde: list[float]
    f_ext: list[float]
    ic_on: bool = True


class _Object(msgspec.Struct):
    holder: str = ""


_DECODERS: dict[str, msgspec.json.Decoder[Any]] = {
    "/meta": msgspec.json.Decoder(dict[str, Any]),
    "/fsm": msgspec.json.Decoder(_Fsm),
    "/hand": msgspec.json.Decoder(_Hand),
    "/controller": msgspec.json.Decoder(_Controller),
    "/object": msgspec.json.Decoder(_Object),
}


@dataclass
class RoundLog:
    """The decoded part of one round file.

    ``complete``: the file was read to its end without damage; ``data_complete``: every message
    was read (the data section is intact, perhaps not the summary after it); ``problem``: why
    reading stopped early (or None); ``bad_messages``: messages on the wanted topics that did not
    decode (skipped).
    Arrays: ``hand_t`` (n,) s, ``hand_p`` (n, 3) m, ``hand_tracked`` (n,); ``ctrl_t`` (m,) s,
    ``ctrl_pos_err`` (m,) = |x_tilde[0:3]| m, ``ctrl_force`` (m,) = |f_ext[0:3]| N, ``ctrl_ic_on``;
    ``fsm``: (t s, from_state, to_state, reason) in log order; ``holder``: (t s, holder).
    ``last_t``: the latest log time read, s (None for an empty file).
    """

    path: Path
    complete: bool = False
    data_complete: bool = False
    problem: str | None = None
    meta: dict[str, Any] | None = None
    fsm: list[tuple[float, str, str, str]] = field(default_factory=list)
    hand_t: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    hand_p: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)))
    hand_tracked: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))
    ctrl_t: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    ctrl_pos_err: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    ctrl_force: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    ctrl_ic_on: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))
    holder: list[tuple[float, str]] = field(default_factory=list)
    last_t: float | None = None
    bad_messages: int = 0
    messages: dict[str, int] = field(default_factory=dict)


def read_round_log(path: str | Path) -> RoundLog:
    """Read ``path`` (an existing file) front to back; never raises for a damaged file.

    Raises OSError only when the file cannot be opened.
    """
    path = Path(path)
    log = RoundLog(path=path)
    hand_t: list[float] = []
    hand_p: list[tuple[float, float, float]] = []
    hand_tr: list[bool] = []
    ctrl_t: list[float] = []
    ctrl_x: list[list[float]] = []
    ctrl_f: list[list[float]] = []
    ctrl_on: list[bool] = []
    last_ns: int | None = None
    counts: dict[str, int] = {}
    with open(path, "rb") as f:
        scan = McapScan(f, TOPICS)
        try:
            for topic, t_ns, data in scan:
                last_ns = t_ns if last_ns is None else max(last_ns, t_ns)
                counts[topic] = counts.get(topic, 0) + 1
                t = t_ns / NS_PER_S
                try:
                    msg = _DECODERS[topic].decode(data)
                except (msgspec.DecodeError, KeyError):
                    log.bad_messages += 1
                    continue
                if topic == "/controller":
                    if len(msg.x_tilde) < 3 or len(msg.f_ext) < 3:
                        log.bad_messages += 1
                        continue
                    ctrl_t.append(t)
                    ctrl_x.append(msg.x_tilde[:3])
                    ctrl_f.append(msg.f_ext[:3])
                    ctrl_on.append(msg.ic_on)
                elif topic == "/hand":
                    hand_t.append(t)
                    hand_p.append(msg.p)
                    hand_tr.append(msg.tracked)
                elif topic == "/fsm":
                    log.fsm.append((t, msg.from_state, msg.to_state, msg.reason))
                elif topic == "/object":
                    log.holder.append((t, msg.holder))
                elif log.meta is None:
                    log.meta = msg
            log.complete = True
        except Exception as exc:  # short reads, struct/zstd/CRC errors: the damaged tail
            log.problem = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            if scan.data_complete:
                log.problem += " (after the data section: every message was read)"
        log.data_complete = scan.data_complete
    log.messages = counts
    log.last_t = None if last_ns is None else last_ns / NS_PER_S
    if hand_t:
        order = np.argsort(np.asarray(hand_t), kind="stable")
        log.hand_t = np.asarray(hand_t)[order]
        log.hand_p = np.asarray(hand_p, dtype=float).reshape(-1, 3)[order]
        log.hand_tracked = np.asarray(hand_tr, dtype=bool)[order]
    if ctrl_t:
        order = np.argsort(np.asarray(ctrl_t), kind="stable")
        log.ctrl_t = np.asarray(ctrl_t)[order]
        log.ctrl_pos_err = np.linalg.norm(np.asarray(ctrl_x, dtype=float), axis=1)[order]
        log.ctrl_force = np.linalg.norm(np.asarray(ctrl_f, dtype=float), axis=1)[order]
        log.ctrl_ic_on = np.asarray(ctrl_on, dtype=bool)[order]
    log.fsm.sort(key=lambda e: e[0])
    log.holder.sort(key=lambda e: e[0])
    return log
