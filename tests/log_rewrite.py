"""Test helper: copy an MCAP log record by record, leaving out channels, editing JSON messages or
replacing messages' bytes."""

from __future__ import annotations

import json
from collections.abc import Callable, Collection
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import Writer


def rewrite_log(
    src: Path,
    dst: Path,
    *,
    drop: Collection[str] = (),
    edit: dict[str, Callable[[dict], None]] | None = None,
    replace: dict[str, dict[int, bytes]] | None = None,
    chunk_size: int | None = None,
) -> Path:
    """Copy `src` to `dst` without the channels in `drop`; `edit[topic]` changes each decoded JSON
    message of that topic in place before it is written back; `replace[topic][k]` is written in place
    of the k-th message (0-based) of that topic, as it is (e.g. damaged bytes); `chunk_size` (bytes)
    as the mcap writer's (its default when None)."""
    edit = edit or {}
    replace = replace or {}
    seen = dict.fromkeys(replace, 0)
    with open(src, "rb") as fin, open(dst, "wb") as fout:
        reader = make_reader(fin)
        summary = reader.get_summary()
        writer = Writer(fout) if chunk_size is None else Writer(fout, chunk_size=chunk_size)
        writer.start(profile="", library="test rewrite")
        schemas = {sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
        channels = {
            cid: writer.register_channel(c.topic, c.message_encoding, schemas.get(c.schema_id, 0), c.metadata)
            for cid, c in summary.channels.items()
            if c.topic not in drop
        }
        for _, channel, message in reader.iter_messages(log_time_order=False):
            if channel.topic in drop:
                continue
            data = message.data
            if channel.topic in edit:
                body = json.loads(data)
                edit[channel.topic](body)
                data = json.dumps(body).encode()
            if channel.topic in replace:
                data = replace[channel.topic].get(seen[channel.topic], data)
                seen[channel.topic] += 1
            writer.add_message(channels[channel.id], log_time=message.log_time, data=data,
                               publish_time=message.publish_time, sequence=message.sequence)
        writer.finish()
    return dst
