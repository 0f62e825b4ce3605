"""MCAP recording core (ROS-free): ros2msg schemas from the installed .msg files, and a writer
of already-serialised CDR messages.

The messages arrive as the raw CDR bytes a ``raw=True`` subscription hands over, which is exactly
what rosbag2's MCAP storage writes, so they go into the file untouched through ``mcap.writer``
(profile "ros2", schema encoding "ros2msg", message encoding "cdr"): the same records
``mcap_ros2.writer.Writer`` produces, without deserialising and re-encoding each message.
Foxglove, rosbag2 and ``mcap_ros2.reader.read_ros2_messages`` read the result.

rosidl_runtime_py is not available as a wheel, so message definitions are read from the .msg
files the interface wheels install under ``<prefix>/share/<package>/msg/``; a definition is the
type's own text followed by each (transitive) dependency after an 80-'=' line and ``MSG: pkg/Name``.
"""
from __future__ import annotations

import os
import re
import sys
import time
from pathlib import Path

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

PRIMITIVES = frozenset("bool byte char float32 float64 int8 uint8 int16 uint16 int32 uint32 "
                       "int64 uint64 string wstring".split())
SEPARATOR = "=" * 80
COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE}


class MessageDefinitionError(LookupError):
    """No .msg definition for a type is installed here."""


def share_dirs() -> list[Path]:
    """Where interface packages put their share/ folders: this Python's prefix (the venv), then
    each $AMENT_PREFIX_PATH entry (a sourced ROS install)."""
    dirs = [Path(sys.prefix) / "share"]
    dirs += [Path(p) / "share" for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)
             if p]
    return [d for d in dirs if d.is_dir()]


def _split_type(type_name: str) -> tuple[str, str]:
    parts = type_name.strip().split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise MessageDefinitionError(f"bad message type {type_name!r}; expected 'pkg/msg/Type'")


def msg_file(type_name: str) -> Path:
    pkg, name = _split_type(type_name)
    for d in share_dirs():
        f = d / pkg / "msg" / f"{name}.msg"
        if f.is_file():
            return f
    raise MessageDefinitionError(f"no definition {pkg}/msg/{name}.msg under "
                                 f"{', '.join(map(str, share_dirs()))}")


def field_types(text: str, pkg: str) -> list[str]:
    """The non-primitive field types a .msg text uses, as 'pkg/Name'."""
    out = []
    for line in text.splitlines():
        tokens = line.split("#", 1)[0].split()
        if len(tokens) < 2 or "=" in tokens[1]:  # blank, comment or constant (NAME=value)
            continue
        base = re.sub(r"\[.*\]$", "", tokens[0]).split("<=")[0]
        if base in PRIMITIVES:
            continue
        out.append(base if "/" in base else f"{pkg}/{base}")
    return out


def message_definition(type_name: str) -> str:
    """The ros2msg schema text of a type with its dependencies (depth-first, each once)."""
    pkg, name = _split_type(type_name)
    root = f"{pkg}/{name}"
    texts: dict[str, str] = {}
    order: list[str] = []

    def visit(t: str) -> None:
        if t in texts:
            return
        p, _ = _split_type(t)
        texts[t] = msg_file(t).read_text()
        if t != root:
            order.append(t)
        for dep in field_types(texts[t], p):
            visit(dep)

    visit(root)
    parts = [texts[root].rstrip("\n")]
    for t in order:
        parts.append(f"{SEPARATOR}\nMSG: {t}\n{texts[t].rstrip(chr(10))}")
    return "\n".join(parts) + "\n"


class McapRecorder:
    """Writes serialised ROS 2 messages to an MCAP file; ``close()`` must run for a valid file
    (the summary section and index are written then)."""

    def __init__(self, path, compression: str = "zstd", chunk_size: int = 1 << 20):
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {list(COMPRESSIONS)}, got "
                             f"{compression!r}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "wb")
        self._writer = Writer(self._fh, chunk_size=chunk_size,
                              compression=COMPRESSIONS[compression])
        self._writer.start(profile="ros2", library="sil_tools.recorder")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self._closed = False

    def add_topic(self, topic: str, type_name: str, metadata: dict | None = None) -> None:
        """Register a topic (and its type's schema once). Raises MessageDefinitionError for a
        type whose definition is not installed here."""
        if topic in self._channels:
            return
        pkg, name = _split_type(type_name)
        full = f"{pkg}/msg/{name}"
        if full not in self._schemas:
            self._schemas[full] = self._writer.register_schema(
                full, SchemaEncoding.ROS2, message_definition(full).encode())
        self._channels[topic] = self._writer.register_channel(
            topic, MessageEncoding.CDR, self._schemas[full], metadata or {})
        self.counts[topic] = 0

    def add_metadata(self, name: str, data: dict) -> None:
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def write(self, topic: str, data: bytes, log_time_ns: int | None = None,
              publish_time_ns: int | None = None) -> None:
        if self._closed:
            raise ValueError(f"recorder for {self.path} is closed")
        if topic not in self._channels:
            raise KeyError(f"topic {topic} was not added to the recorder")
        t = time.time_ns() if log_time_ns is None else int(log_time_ns)
        self._writer.add_message(self._channels[topic], log_time=t, data=bytes(data),
                                 publish_time=t if publish_time_ns is None else publish_time_ns,
                                 sequence=self.counts[topic])
        self.counts[topic] += 1

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._writer.finish()
            self._fh.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
