"""Reading our bags back: the complete file through its index, a damaged one as far as it goes.

A bag whose recorder was killed has no summary or footer. The seeking reader then
fails, and the records are streamed from the start instead: every complete chunk is
returned, and ``BagContents.damage`` says exactly what is missing: the file size, the byte
up to which records are complete, how many bytes after it are a cut-off record, the
messages recovered per topic and their time span, and whether ``metadata.yaml`` exists.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader


class BagError(RuntimeError):
    """The bag cannot be read at all (missing, empty, not an MCAP file)."""


@dataclass(frozen=True)
class RecordedMessage:
    topic: str
    type_name: str
    log_time_ns: int
    data: bytes


@dataclass
class BagContents:
    path: Path
    messages: list[RecordedMessage]
    topic_types: dict[str, str]
    topic_qos: dict[str, list[dict]] = field(default_factory=dict)
    damage: str | None = None  # None: the file is complete

    def of_topic(self, topic: str) -> list[RecordedMessage]:
        return [m for m in self.messages if m.topic == topic]


def mcap_file(path: str | Path) -> Path:
    """The ``.mcap`` of a bag directory, or the path itself if it is a file."""
    path = Path(path)
    if path.is_dir():
        files = sorted(path.glob("*.mcap"))
        if not files:
            raise BagError(f"{path} holds no .mcap file")
        return files[0]
    if not path.is_file():
        raise BagError(f"no bag at {path}")
    return path


def read_bag(path: str | Path) -> BagContents:
    """All messages in log-time order; a truncated file yields its complete part."""
    file = mcap_file(path)
    if file.stat().st_size == 0:
        raise BagError(f"{file} is empty")
    messages: list[RecordedMessage] = []
    types: dict[str, str] = {}
    qos: dict[str, list[dict]] = {}
    damage = None

    def collect(schema, channel, message) -> None:
        types[channel.topic] = schema.name if schema else ""
        if channel.topic not in qos and "offered_qos_profiles" in channel.metadata:
            qos[channel.topic] = yaml.safe_load(channel.metadata["offered_qos_profiles"]) or []
        messages.append(RecordedMessage(channel.topic, types[channel.topic], message.log_time, message.data))

    with file.open("rb") as stream:
        try:
            reader = make_reader(stream)
            summary = reader.get_summary()
            if summary is None:
                raise McapError("no summary section")
            for schema, channel, message in reader.iter_messages(log_time_order=True):
                collect(schema, channel, message)
        except (McapError, EOFError, ValueError, OSError):
            messages.clear()
            stream.seek(0)
            cut, good_bytes = _stream_until_damage(NonSeekingReader(stream), stream, collect)
            damage = _describe_damage(file, cut, good_bytes, messages)
    if not messages and damage is not None and not types:
        raise BagError(f"{file}: no complete message could be read ({damage})")
    messages.sort(key=lambda m: m.log_time_ns)
    return BagContents(file, messages, types, qos, damage)


def _stream_until_damage(reader: NonSeekingReader, stream, collect) -> tuple[Exception | None, int]:
    """Collect messages until the stream ends or breaks: (the error at the cut or None, the
    offset up to which records were read whole)."""
    iterator: Iterator = reader.iter_messages(log_time_order=False)
    good_bytes = 0
    while True:
        try:
            schema, channel, message = next(iterator)
        except StopIteration:
            return None, stream.tell()
        except Exception as error:  # the mcap stream reader raises several kinds at a cut
            return error, good_bytes
        collect(schema, channel, message)
        good_bytes = stream.tell()  # a chunk is read whole before its messages come out


def _describe_damage(
    file: Path,
    cut: Exception | None,
    good_bytes: int,
    messages: list[RecordedMessage],
) -> str:
    size = file.stat().st_size
    metadata = file.parent / "metadata.yaml"
    parts = [
        f"{file.name} is truncated, the recorder did not finish it (no summary and footer; "
        f"{'metadata.yaml present' if metadata.is_file() else 'no metadata.yaml'})"
    ]
    if cut is None:
        parts.append(f"all {size} bytes are complete records")
    else:
        parts.append(
            f"records are complete up to byte {good_bytes} of {size}; the last {size - good_bytes} "
            f"bytes are a cut-off record and are lost ({type(cut).__name__}: {cut})"
        )
    if messages:
        counts: dict[str, int] = {}
        for m in messages:
            counts[m.topic] = counts.get(m.topic, 0) + 1
        first, last = min(m.log_time_ns for m in messages), max(m.log_time_ns for m in messages)
        per_topic = ", ".join(f"{topic} {n}" for topic, n in sorted(counts.items()))
        span_s = (last - first) * 1e-9
        parts.append(f"recovered {len(messages)} messages ({per_topic}) received over {span_s:.3f} s")
    else:
        parts.append("no complete message")
    return "; ".join(parts)
