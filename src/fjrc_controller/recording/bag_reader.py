"""Reading our bags back: the complete file through its index, a damaged one as far as it goes.

A bag whose recorder was killed has no summary or footer. The seeking reader then
fails, and the records are streamed from the start instead: every complete chunk is
returned, and ``BagContents.damage`` says where and why reading stopped.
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
        except (McapError, EOFError, ValueError, OSError) as error:
            messages.clear()
            stream.seek(0)
            damage = _stream_until_damage(NonSeekingReader(stream), collect)
            if damage is None:
                damage = f"file has no index ({error}); read sequentially"
    if not messages and damage is not None and not types:
        raise BagError(f"{file}: no complete message could be read ({damage})")
    messages.sort(key=lambda m: m.log_time_ns)
    return BagContents(file, messages, types, qos, damage)


def _stream_until_damage(reader: NonSeekingReader, collect) -> str | None:
    iterator: Iterator = reader.iter_messages(log_time_order=False)
    count = 0
    while True:
        try:
            schema, channel, message = next(iterator)
        except StopIteration:
            return None
        except Exception as error:  # the mcap stream reader raises several kinds at a cut
            return f"truncated or damaged after {count} complete messages ({type(error).__name__}: {error})"
        collect(schema, channel, message)
        count += 1
