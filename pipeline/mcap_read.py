"""Reading boxintent MCAP logs: `read_log`, its truncation-tolerant reader, `repair_log` and `log_info`.

`read_log` decodes the channels of `pipeline.mcap_format` back into the project's records
(`LogMessage`), in log-time order through the chunk index of a finished file. A file without a
footer (the writer was killed) is read in file order up to its last complete chunk, with a
`TruncatedLogWarning`, and `repair_log` rewrites it as a finished, indexed MCAP. `log_info`
summarises a log; `checked_log_path` checks that a path names an MCAP file.
"""

from __future__ import annotations

import heapq
import json
import os
import struct
import warnings
from collections import Counter
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.decoder import DecoderFactory
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, ChunkIndex, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.summary import Summary
from mcap.writer import CompressionType, Writer

from pipeline.errors import InputError, refuse_special_file
from pipeline.mcap_format import (
    LOG_FORMAT_VERSION,
    MCAP_MAGIC,
    TOPIC_ACTIVE,
    TOPIC_ANNOTATIONS,
    TOPIC_ARENA,
    TOPIC_CONFIG,
    TOPIC_DETECTIONS,
    TOPIC_FEATURES,
    TOPIC_IMAGE,
    TOPIC_INTENT,
    TOPIC_PUSHES,
    TOPIC_TRACKS,
    TOPIC_WORLD,
    default_compression,
    package_version,
    proto_topics,
)
from pipeline.records import (
    ActivePush,
    ArenaCalibration,
    Detection,
    IntentEstimate,
    Observation,
    PartialView,
    PushEvent,
    Track,
    ns_to_s,
)


class TruncatedLogWarning(UserWarning):
    """The log has no footer (the writer was killed), or its summary section is damaged: it was
    read in file order up to its last complete chunk."""


@dataclass(frozen=True, slots=True)
class FeatureVector:
    """One `/features` message: the observation and the name of each of its D values."""

    observation: Observation
    names: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class LogMessage:
    """One decoded log message.

    `value` by topic: /config dict; /arena ArenaCalibration; /camera/image JPEG bytes;
    /detections list[Detection]; /tracks list[Track]; /pushes list[PushEvent];
    /pushes/active list[ActivePush]; /features FeatureVector; /intent IntentEstimate;
    Foxglove view topics their protobuf message; unknown JSON topics the decoded JSON.
    `frame` is the video frame index for per-frame topics, else None. `data` holds the
    message's bytes as stored, so that a record passed on unchanged need not be encoded again.
    """

    topic: str
    t_ns: int
    frame: int | None
    value: Any
    data: bytes = b""


class _Decoders(DecoderFactory):
    """JSON messages -> Python objects; Foxglove protobuf messages -> their generated classes."""

    def __init__(self) -> None:
        self._proto = {cls.DESCRIPTOR.full_name: cls for cls in proto_topics().values()}

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Any:
        if message_encoding == "json":
            return json.loads
        if message_encoding == "protobuf" and schema is not None and schema.name in self._proto:
            return self._proto[schema.name].FromString
        return None


def _pair(v: Any) -> tuple[float, float]:
    return (v[0], v[1])


def _partial(v: Any) -> PartialView | None:
    return None if v is None else PartialView(tuple(_pair(p) for p in v["hull_m"]), v["max_extent_m"])


def _to_record(topic: str, t_ns: int, frame: int, obj: Any) -> tuple[int | None, Any]:
    """Decoded message -> (frame or None, project record(s)) for the topics `McapLogger` writes."""
    if topic == TOPIC_DETECTIONS:
        f = obj["frame"]
        return f, [
            Detection(
                f, t_ns, d["color"], _pair(d["xy_px"]), _pair(d["xy_m"]), d["area_px"], _partial(d.get("partial"))
            )
            for d in obj["detections"]
        ]
    if topic == TOPIC_TRACKS:
        f = obj["frame"]
        return f, [
            Track(
                f,
                t_ns,
                d["track_id"],
                d["color"],
                _pair(d["xy_m"]),
                _pair(d["v_mps"]),
                d["visible"],
                d["pos_std_m"],
            )
            for d in obj["tracks"]
        ]
    if topic == TOPIC_IMAGE:
        return frame, obj.data
    if topic in (TOPIC_ANNOTATIONS, TOPIC_WORLD):
        return frame, obj
    if topic == TOPIC_PUSHES:
        return None, [
            PushEvent(
                d["track_id"],
                d["color"],
                d["t_start_ns"],
                d["t_end_ns"],
                _pair(d["start_xy_m"]),
                _pair(d["end_xy_m"]),
            )
            for d in obj["pushes"]
        ]
    if topic == TOPIC_ACTIVE:
        return None, [
            ActivePush(
                d["track_id"],
                d["color"],
                d["t_start_ns"],
                _pair(d["start_xy_m"]),
                _pair(d["xy_m"]),
                _pair(d["v_mps"]),
            )
            for d in obj["active"]
        ]
    if topic == TOPIC_FEATURES:
        observation = Observation(t_ns, np.asarray(obj["values"], dtype=float), obj.get("n_boxes"))
        return None, FeatureVector(observation, tuple(obj["names"]))
    if topic == TOPIC_INTENT:
        p = obj["p"]
        return None, IntentEstimate(t_ns, obj["label"], (p[0], p[1], p[2]), obj.get("observed") is not False)
    if topic == TOPIC_ARENA:
        return None, ArenaCalibration(obj["cx_px"], obj["cy_px"], obj["r_px"], obj["radius_m"])
    return None, obj


def _corruption_errors() -> tuple[type[BaseException], ...]:
    from google.protobuf.message import DecodeError

    return (*_truncation_errors(), DecodeError, KeyError, TypeError, IndexError, OverflowError, RuntimeError)


def _truncation_errors() -> tuple[type[BaseException], ...]:
    errors: list[type[BaseException]] = [McapError, struct.error, EOFError, ValueError, UnicodeDecodeError]
    try:
        import zstandard

        errors.append(zstandard.ZstdError)
    except ImportError:
        pass
    return tuple(errors)


# Reads up to this size go straight to the file: the stream reader reads field by field, and a
# position lookup on each of those reads doubled the time of a file-order scan.
_UNBOUNDED_READ_BYTES = 1 << 16


class _BoundedReads:
    """A log opened for reading whose large reads ask for no more than the bytes left in the file.

    The readers take record and chunk lengths from the file itself; one damaged length field would
    otherwise ask for exabytes (a MemoryError, not a readable error). Read short, the record ends
    early and reads as a truncated log."""

    def __init__(self, path: Path) -> None:
        self._f = open(path, "rb")  # noqa: SIM115 (closed by __exit__ / close)
        self._size = os.fstat(self._f.fileno()).st_size

    def read(self, n: int | None = -1) -> bytes:
        if n is None or n < 0:
            return self._f.read()
        if n <= _UNBOUNDED_READ_BYTES:
            return self._f.read(n)
        return self._f.read(min(n, max(self._size - self._f.tell(), 0)))

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        return self._f.seek(offset, whence)

    def tell(self) -> int:
        return self._f.tell()

    def seekable(self) -> bool:
        return True

    def readable(self) -> bool:
        return True

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> _BoundedReads:
        return self

    def __exit__(self, *exc: object) -> None:
        self._f.close()


@dataclass(slots=True)
class _Scan:
    """Sequential scan of a possibly truncated MCAP file; `truncated` is set when the stream ends early."""

    path: Path
    truncated: bool = False

    def records(self) -> Iterator[Any]:
        errors = _truncation_errors()
        with _BoundedReads(self.path) as f:
            it = StreamReader(f, skip_magic=False).records
            while True:
                try:
                    record = next(it)
                except StopIteration:
                    return
                except errors:
                    self.truncated = True
                    return
                yield record


def checked_log_path(path: str | Path) -> Path:
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{p}: is a directory, expected an MCAP log (e.g. {p / 'run.mcap'})")
    refuse_special_file(p, "an MCAP log")
    if not p.is_file():
        raise InputError(f"no such MCAP log: {p}")
    try:
        with _BoundedReads(p) as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise InputError(f"{p}: cannot read ({exc.strerror})") from None
    if head != MCAP_MAGIC:
        raise InputError(f"not an MCAP file (bad magic bytes): {p}")
    return p


def _complete_summary(path: Path) -> tuple[bool, Summary | None]:
    """(complete, summary): complete when the file ends in a footer and magic and its summary
    section reads, i.e. the writer finished it; summary None when a finished file has none."""
    with _BoundedReads(path) as f:
        try:
            f.seek(-len(MCAP_MAGIC), os.SEEK_END)
        except OSError:
            return False, None
        if f.read() != MCAP_MAGIC:
            return False, None
        f.seek(0)
        try:
            return True, make_reader(f).get_summary()
        except (*_truncation_errors(), OSError):  # OSError: shorter than a footer
            return False, None


# A Footer record: opcode, length, then summary start, summary offset start (u64 each) and CRC (u32).
FOOTER_OPCODE = 0x02
FOOTER_RECORD_BYTES = 1 + 8 + 8 + 8 + 4


def _ends_in_footer(path: Path) -> bool:
    """True when the file ends in a Footer record and the magic: the writer finished it, whether or
    not the summary section before the footer still reads."""
    tail = len(MCAP_MAGIC) + FOOTER_RECORD_BYTES
    with _BoundedReads(path) as f:
        try:
            f.seek(-tail, os.SEEK_END)
        except OSError:
            return False
        end = f.read()
    return end[0] == FOOTER_OPCODE and end[-len(MCAP_MAGIC):] == MCAP_MAGIC


def _stream_read_reason(path: Path) -> str:
    """Why a log is read in file order rather than through its index."""
    if _ends_in_footer(path):
        # Damage to the index at the end, not a killed writer: the data before it may all be there.
        return "log's summary section is damaged (its footer is there)"
    return "log is truncated (no footer)"


def _is_complete(path: Path) -> bool:
    """True when the file ends in a footer and magic, i.e. it was finished and has a readable summary."""
    return _complete_summary(path)[0]


def _check_config(path: Path, config: Mapping[str, Any] | None) -> None:
    if config is None:
        return
    got = config.get("log_format_version")
    if got != LOG_FORMAT_VERSION:
        raise InputError(
            f"{path}: log_format_version {got!r} is not supported (this tool reads version {LOG_FORMAT_VERSION})"
        )


def _check_channels(path: Path, topics: set[str], require: Iterable[str], truncated: bool) -> None:
    if not topics and truncated:
        return
    if TOPIC_CONFIG not in topics:
        raise InputError(f"{path}: not a boxintent log (no {TOPIC_CONFIG} channel)")
    missing = [t for t in require if t not in topics]
    if missing:
        raise InputError(f"{path}: log has no {', '.join(missing)} channel, needed here")


def _header_scan(path: Path) -> tuple[set[str], dict[str, Any] | None, bool]:
    """Channels declared before the first message, and the config if the first message is /config."""
    scan = _Scan(path)
    channels: dict[int, str] = {}
    config = None
    for record in scan.records():
        if isinstance(record, Channel):
            channels[record.id] = record.topic
        elif isinstance(record, Message):
            if channels.get(record.channel_id) == TOPIC_CONFIG:
                config = json.loads(record.data)
            break
    return set(channels.values()), config, scan.truncated


def _read_config_checked(path: Path, summary: Summary) -> dict[str, Any] | None:
    """`_read_config_indexed`, a damaged chunk on the way refused with a one-line InputError."""
    try:
        return _read_config_indexed(path, summary)
    except _corruption_errors() as exc:
        raise InputError(
            f"{path}: corrupted log ({type(exc).__name__}); `boxintent mcap-repair` may recover it"
        ) from None


def _read_config_indexed(path: Path, summary: Summary | None = None) -> dict[str, Any] | None:
    if summary is None:
        with _BoundedReads(path) as f:
            summary = make_reader(f).get_summary()
    if summary is None:
        return None
    for _, _, _, obj, _ in _indexed_messages(path, summary, {TOPIC_CONFIG}, None, None):
        return obj
    return None


def read_log(
    path: str | Path,
    *,
    topics: Iterable[str] | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
    require: Iterable[str] = (),
) -> Iterator[LogMessage]:
    """Decoded messages of a boxintent MCAP log with `start_ns <= t_ns < end_ns`, in log-time order.

    The file is checked at once (missing file, not MCAP, no `/config` channel, a channel in
    `require` missing, other `log_format_version` -> InputError); messages are read lazily. A file
    without a footer (writer killed) is read in file order up to its last complete chunk, with a
    `TruncatedLogWarning`.
    """
    p = checked_log_path(path)
    wanted = None if topics is None else set(topics)
    require = tuple(require)
    complete, summary = _complete_summary(p)
    if complete:
        present = {c.topic for c in summary.channels.values()} if summary else set()
        config = _read_config_checked(p, summary) if summary else None
        _check_channels(p, present, require, truncated=False)
        _check_config(p, config)
        assert summary is not None  # _check_channels found the /config channel in it
        return _iter_indexed(p, summary, wanted, start_ns, end_ns)
    present, config, _ = _header_scan(p)
    _check_channels(p, present, require, truncated=True)
    _check_config(p, config)
    return _iter_truncated(p, wanted, start_ns, end_ns)


def _iter_indexed(
    p: Path, summary: Summary, wanted: set[str] | None, start_ns: int | None, end_ns: int | None
) -> Iterator[LogMessage]:
    count = 0
    messages = _indexed_messages(p, summary, wanted, start_ns, end_ns)
    while True:
        # A log with an intact footer can still hold damaged chunks or messages: every decoder's
        # own error (compression, protobuf, JSON, a missing field) is the user's corrupt file.
        try:
            item = next(messages, None)
            if item is None:
                return
            topic, log_time, sequence, obj, data = item
            frame, value = _to_record(topic, log_time, sequence, obj)
        except _corruption_errors() as exc:
            raise _corrupted_after(p, count, exc) from None
        count += 1
        yield LogMessage(topic, log_time, frame, value, data)


def _corrupted_after(p: Path, count: int, exc: Exception) -> InputError:
    return InputError(
        f"{p}: corrupted log after {count} messages ({type(exc).__name__}); "
        "`boxintent mcap-repair` may recover the intact part"
    )


# Record layouts of the MCAP format (little-endian): every record is opcode u8, length u64,
# body; a Chunk body starts with start/end time u64, uncompressed size u64, CRC u32 and the
# compression name (u32 length + UTF-8), then its records (u64 length + bytes); a Message
# body is channel id u16, sequence u32, log time u64, publish time u64, then the data.
_OP_MESSAGE = 0x05
_OP_CHUNK = 0x06
_RECORD_HEAD = struct.Struct("<BQ")
_CHUNK_HEAD = struct.Struct("<QQQII")
_MESSAGE_HEAD = struct.Struct("<HIQQ")
_U64 = struct.Struct("<Q")


def _indexed_messages(
    p: Path, summary: Summary, wanted: set[str] | None, start_ns: int | None, end_ns: int | None
) -> Iterator[tuple[str, int, int, Any, bytes]]:
    """(topic, log time, sequence, decoded message, message bytes) of a finished log, in log-time order.

    The order of the mcap library's indexed reader (ties by chunk, then position in the
    chunk), reading only the chunks that hold a wanted channel and decoding only the wanted
    messages; the chunk records are parsed here as the per-message cost of the library's
    record objects dominates reading a run back.
    """
    if not summary.chunk_indexes:
        yield from _library_messages(p, wanted, start_ns, end_ns)
        return
    decoders = _Decoders()
    channels: dict[int, tuple[str, Any]] = {}
    for cid, ch in summary.channels.items():
        if wanted is None or ch.topic in wanted:
            schema = summary.schemas.get(ch.schema_id) if ch.schema_id else None
            channels[cid] = (ch.topic, decoders.decoder_for(ch.message_encoding, schema))
    chunks = [
        ci
        for ci in summary.chunk_indexes
        if not (start_ns is not None and ci.message_end_time < start_ns)
        and not (end_ns is not None and ci.message_start_time >= end_ns)
        and (not ci.message_index_offsets or any(cid in channels for cid in ci.message_index_offsets))
    ]
    # One heap of chunks (keyed by their first message time) and of the messages of the chunks
    # opened so far: a chunk is opened before any message later than its start is handed out.
    heap: list[tuple[int, int, int, Any]] = [
        (ci.message_start_time, ci.chunk_start_offset, -1, i) for i, ci in enumerate(chunks)
    ]
    heapq.heapify(heap)
    with _BoundedReads(p) as f:
        while heap:
            log_time, offset, position, item = heapq.heappop(heap)
            if position < 0:
                for message in _chunk_messages(f, chunks[item], channels, start_ns, end_ns):
                    heapq.heappush(heap, (message[0], offset, message[1], message))
                continue
            _, _, cid, sequence, data = item
            topic, decode = channels[cid]
            yield topic, log_time, sequence, decode(data) if decode is not None else data, data


def _chunk_messages(
    f: IO[bytes], ci: ChunkIndex, channels: Mapping[int, Any], start_ns: int | None, end_ns: int | None
) -> list[tuple[int, int, int, int, bytes]]:
    """(log time, position, channel id, sequence, data) of the chunk's messages on `channels`."""
    f.seek(ci.chunk_start_offset)
    raw = f.read(ci.chunk_length)
    op, _ = _RECORD_HEAD.unpack_from(raw, 0)
    if op != _OP_CHUNK:
        raise McapError(f"expected a chunk at offset {ci.chunk_start_offset}, found opcode {op}")
    _, _, size, _, name_len = _CHUNK_HEAD.unpack_from(raw, _RECORD_HEAD.size)
    o = _RECORD_HEAD.size + _CHUNK_HEAD.size
    compression = raw[o : o + name_len].decode()
    o += name_len
    (data_len,) = _U64.unpack_from(raw, o)
    data = raw[o + _U64.size : o + _U64.size + data_len]
    if len(data) != data_len:
        raise EOFError(f"chunk at offset {ci.chunk_start_offset} is cut short")
    buf = _decompress(compression, data, size)
    out = []
    o, n = 0, len(buf)
    while o < n:
        op, length = _RECORD_HEAD.unpack_from(buf, o)
        body = o + _RECORD_HEAD.size
        end = body + length
        if end > n:
            raise EOFError(f"record in the chunk at offset {ci.chunk_start_offset} is cut short")
        if op == _OP_MESSAGE:
            cid, sequence, log_time, _ = _MESSAGE_HEAD.unpack_from(buf, body)
            if (
                cid in channels
                and (start_ns is None or log_time >= start_ns)
                and (end_ns is None or log_time < end_ns)
            ):
                out.append((log_time, o, cid, sequence, buf[body + _MESSAGE_HEAD.size : end]))
        o = end
    return out


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "zstd":
        import zstandard

        return zstandard.decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    if compression == "":
        return data
    raise McapError(f"unsupported chunk compression {compression!r}")


def _library_messages(
    p: Path, wanted: set[str] | None, start_ns: int | None, end_ns: int | None
) -> Iterator[tuple[str, int, int, Any, bytes]]:
    """`_indexed_messages` through the mcap library, for finished files without chunk indexes."""
    with _BoundedReads(p) as f:
        reader = make_reader(f, decoder_factories=[_Decoders()])
        for _, channel, message, obj in reader.iter_decoded_messages(
            topics=None if wanted is None else sorted(wanted), starting_at=start_ns, ending_before=end_ns
        ):
            yield channel.topic, message.log_time, message.sequence, obj, message.data


def _iter_truncated(p: Path, wanted: set[str] | None, start_ns: int | None, end_ns: int | None) -> Iterator[LogMessage]:
    decoders = _Decoders()
    schemas: dict[int, Schema] = {}
    channels: dict[int, tuple[Channel, Any]] = {}
    scan = _Scan(p)
    count = 0
    for record in scan.records():
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            decode = decoders.decoder_for(record.message_encoding, schemas.get(record.schema_id))
            channels[record.id] = (record, decode)
        elif isinstance(record, Message) and record.channel_id in channels:
            channel, decode = channels[record.channel_id]
            t = record.log_time
            if (
                (wanted is not None and channel.topic not in wanted)
                or (start_ns is not None and t < start_ns)
                or (end_ns is not None and t >= end_ns)
            ):
                continue
            # A killed run's log can be damaged inside its complete chunks too (a disk error):
            # the same one-line error as a finished log's.
            try:
                obj = decode(record.data) if decode is not None else record.data
                frame, value = _to_record(channel.topic, t, record.sequence, obj)
            except _corruption_errors() as exc:
                raise _corrupted_after(p, count, exc) from None
            count += 1
            yield LogMessage(channel.topic, t, frame, value, record.data)
    if scan.truncated:
        warnings.warn(
            TruncatedLogWarning(f"{p}: {_stream_read_reason(p)}; read up to its last complete chunk"),
            stacklevel=2,
        )


def repair_log(src: str | Path, dst: str | Path) -> int:
    """Rewrite a (possibly truncated) log as a finished, indexed MCAP at `dst`; returns the message count.

    Every complete chunk of `src` is kept, with its schemas, channels and message times; `dst` may
    equal `src` (written to a temporary file, then renamed). A message that does not decode as its
    channel's record (damage inside it) is left out, so that the repaired log reads; the count left
    out, and a damaged record that ends the readable part of a finished log, are warned about.
    """
    p = checked_log_path(src)
    # Asked now: `dst` may be `src`, which is finished once repaired.
    finished = _is_complete(p)
    out = Path(dst)
    tmp = out.with_name(out.name + ".repair-tmp")
    compression = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
    count = 0
    dropped: Counter[str] = Counter()
    scan = _Scan(p)
    decoders = _Decoders()
    with open(tmp, "wb") as f:
        writer = Writer(f, compression=compression[default_compression()])
        writer.start(profile="", library=f"boxintent {package_version()} (repaired)")
        schemas: dict[int, Schema] = {}
        schema_ids: dict[int, int] = {}
        channels: dict[int, tuple[int, str, Any]] = {}  # source id -> (written id, topic, decoder)
        for record in scan.records():
            if isinstance(record, Schema) and record.id not in schema_ids:
                schemas[record.id] = record
                schema_ids[record.id] = writer.register_schema(record.name, record.encoding, record.data)
            elif isinstance(record, Channel) and record.id not in channels:
                written = writer.register_channel(
                    record.topic,
                    record.message_encoding,
                    schema_ids.get(record.schema_id, 0),
                    record.metadata,
                )
                decode = decoders.decoder_for(record.message_encoding, schemas.get(record.schema_id))
                channels[record.id] = (written, record.topic, decode)
            elif isinstance(record, Message) and record.channel_id in channels:
                written, topic, decode = channels[record.channel_id]
                if not _decodes(topic, record, decode):
                    dropped[topic] += 1
                    continue
                writer.add_message(
                    written,
                    log_time=record.log_time,
                    data=record.data,
                    publish_time=record.publish_time,
                    sequence=record.sequence,
                )
                count += 1
        writer.finish()
    os.replace(tmp, out)
    _warn_repair_losses(p, dropped, cut_short=scan.truncated and finished)
    return count


def _decodes(topic: str, record: Message, decode: Any) -> bool:
    """Whether a message reads back as its channel's record, as `read_log` would read it."""
    try:
        obj = decode(record.data) if decode is not None else record.data
        _to_record(topic, record.log_time, record.sequence, obj)
    except _corruption_errors():
        return False
    return True


def _warn_repair_losses(p: Path, dropped: Counter[str], *, cut_short: bool) -> None:
    """Say what a repair could not keep: messages damaged inside, and the part of a finished log
    after a damaged chunk (a killed run's missing tail is expected and not warned about here)."""
    if dropped:
        by_topic = ", ".join(f"{n} {topic}" for topic, n in sorted(dropped.items()))
        total = sum(dropped.values())
        warnings.warn(
            f"{p}: left out {total} message{'s' if total != 1 else ''} damaged beyond decoding ({by_topic})",
            stacklevel=3,
        )
    if cut_short:
        warnings.warn(f"{p}: a damaged record ends the readable part of the log; what follows it is lost",
                      stacklevel=3)


def is_complete_log(path: str | Path) -> bool:
    """Whether a log was finished (it has its footer and summary), i.e. its run was not killed."""
    return _is_complete(checked_log_path(path))


def log_info(path: str | Path) -> dict[str, Any]:
    """Summary of a log: channels with schema and message counts, time span, truncated flag, config."""
    p = checked_log_path(path)
    channels: dict[str, dict[str, Any]] = {}
    truncated = not _is_complete(p)
    start = end = None
    total = 0
    config = None
    if not truncated:
        with _BoundedReads(p) as f:
            summary = make_reader(f).get_summary()
        if summary is not None:
            stats = summary.statistics
            for c in summary.channels.values():
                s = summary.schemas.get(c.schema_id)
                channels[c.topic] = {
                    "message_encoding": c.message_encoding,
                    "schema": s.name if s else "",
                    "schema_encoding": s.encoding if s else "",
                    "count": stats.channel_message_counts.get(c.id, 0) if stats else None,
                }
            if stats is not None and stats.message_count:
                total, start, end = stats.message_count, stats.message_start_time, stats.message_end_time
        config = _read_config_checked(p, summary) if TOPIC_CONFIG in channels else None
    else:
        schemas: dict[int, Schema] = {}
        by_id: dict[int, str] = {}
        for record in _Scan(p).records():
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                s = schemas.get(record.schema_id)
                by_id[record.id] = record.topic
                channels[record.topic] = {
                    "message_encoding": record.message_encoding,
                    "schema": s.name if s else "",
                    "schema_encoding": s.encoding if s else "",
                    "count": 0,
                }
            elif isinstance(record, Message) and record.channel_id in by_id:
                topic = by_id[record.channel_id]
                channels[topic]["count"] += 1
                total += 1
                t = record.log_time
                start = t if start is None else min(start, t)
                end = t if end is None else max(end, t)
                if topic == TOPIC_CONFIG and config is None:
                    config = json.loads(record.data)
    return {
        "path": str(p),
        "truncated": truncated,
        "message_count": total,
        "channels": channels,
        "start_ns": start,
        "end_ns": end,
        "duration_s": ns_to_s(end - start) if start is not None and end is not None else 0.0,
        "config": config,
    }
