# Copyright 2026 The dcnlp_planner Authors
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""rosbag2-layout MCAP bags: schemas, writing, reading, recovery. No rclpy here.

A bag is a directory holding ``metadata.yaml`` and ``<name>_0.mcap``, as Jazzy's rosbag2
writes it: profile ``ros2``, schemas ``ros2msg`` holding the full definition text with each
dependency appended after a line of 80 ``=`` and ``MSG: pkg/msg/Type``, channels with
``cdr`` encoding and ``offered_qos_profiles`` metadata identical to metadata.yaml's.

Crash safety: every message goes into a chunk of its own and the file is flushed after it,
so a process killed with SIGKILL leaves every message written so far readable
(:func:`read_bag` tolerates the missing summary; :func:`recover_bag` rewrites a valid bag).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import io
import json
from pathlib import Path
import re
import struct
import threading
from typing import Sequence

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
import yaml

from dcnlp_planner.errors import BagError
from dcnlp_planner.share import find_share_dir, searched

SEPARATOR = "=" * 80
PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
              "int32", "uint32", "int64", "uint64", "string", "wstring"}
ROSBAG2_VERSION = 9


def _share_dir(package: str) -> Path:
    share = find_share_dir(package)
    if share is None:
        raise BagError(
            f"message package {package!r} not found in the ament index of {searched()}: install "
            "it (pip install ros-jazzy-common-interfaces, or source a ROS 2 Jazzy set-up), or "
            "set AMENT_PREFIX_PATH to the prefix that holds it")
    return share


def _msg_file(type_name: str, suffix: str) -> Path:
    pkg, kind, name = _split(type_name)
    path = _share_dir(pkg) / kind / f"{name}{suffix}"
    if not path.is_file():
        raise BagError(f"no {suffix} file for {type_name} at {path}")
    return path


def _split(type_name: str) -> tuple[str, str, str]:
    parts = type_name.split("/")
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    raise BagError(f"not a ROS type name: {type_name!r}")


def _field_types(text: str, package: str) -> list[str]:
    """Complex field types of a .msg text, as ``pkg/msg/Type``."""
    out = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        type_token, _, rest = line.partition(" ")
        if "=" in rest.split(maxsplit=1)[0]:
            continue  # a constant: "int8 NAME=1"
        base = re.sub(r"\[.*\]$", "", type_token)
        base = re.sub(r"<=\d+$", "", base)
        if base in PRIMITIVES:
            continue
        if "/" in base:
            pkg, name = base.split("/")[0], base.split("/")[-1]
        else:
            pkg, name = package, base
        out.append(f"{pkg}/msg/{name}")
    return out


def message_definition(type_name: str) -> str:
    """Return the ``ros2msg`` schema text of ``type_name``, every dependency appended."""
    pkg, _, _ = _split(type_name)
    main = _msg_file(type_name, ".msg").read_text()
    seen, order, queue = {type_name}, [], _field_types(main, pkg)
    while queue:
        dep = queue.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        text = _msg_file(dep, ".msg").read_text()
        order.append((dep, text))
        queue.extend(_field_types(text, _split(dep)[0]))
    parts = [main.rstrip("\n")]
    for dep, text in order:
        parts.append(f"{SEPARATOR}\nMSG: {dep}\n{text.rstrip()}")
    return "\n".join(parts) + "\n"


def type_hash(type_name: str) -> str:
    """RIHS01 type description hash of ``type_name``, from its ``.json`` description."""
    data = json.loads(_msg_file(type_name, ".json").read_text())
    for entry in data.get("type_hashes", []):
        if entry.get("type_name") == type_name:
            return entry["hash_string"]
    raise BagError(f"no type hash for {type_name} in its .json description")


@dataclass(frozen=True)
class QosInfo:
    """The offered QoS of a recorded topic, as rosbag2 stores it."""

    reliability: str = "reliable"
    durability: str = "volatile"
    depth: int = 10

    def as_dict(self) -> dict:
        infinite = {"sec": 2147483647, "nsec": 4294967295}  # rmw's "unset" durations
        return {"history": "keep_last", "depth": self.depth, "reliability": self.reliability,
                "durability": self.durability, "deadline": dict(infinite),
                "lifespan": dict(infinite), "liveliness": "automatic",
                "liveliness_lease_duration": dict(infinite),
                "avoid_ros_namespace_conventions": False}


def _qos_yaml(qos: QosInfo) -> str:
    return yaml.safe_dump([qos.as_dict()], default_flow_style=False, sort_keys=False).strip()


@dataclass
class _Topic:
    name: str
    type_name: str
    qos: QosInfo
    channel_id: int
    count: int = 0


class BagWriter:
    """Writes one rosbag2-layout MCAP bag; use as a context manager or call :meth:`close`.

    ``write`` takes already CDR-serialized bytes and a log time (ns since the epoch).
    Thread-safe; every message is on disk (flushed) when ``write`` returns.
    """

    def __init__(self, directory, name: str | None = None,
                 metadata: dict[str, str] | None = None) -> None:
        self.directory = Path(directory)
        self.name = name or self.directory.name
        try:
            self.directory.mkdir(parents=True, exist_ok=False)
            self.path = self.directory / f"{self.name}_0.mcap"
            self._file = open(self.path, "wb")
        except OSError as err:
            raise BagError(f"cannot create bag {self.directory}: {err.strerror or err}") from err
        self._lock = threading.Lock()
        self._writer = Writer(self._file, chunk_size=1, compression=CompressionType.NONE)
        self._writer.start(profile="ros2", library="dcnlp_planner")
        if metadata:
            self._writer.add_metadata("dcnlp_planner", dict(metadata))
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, int] = {}
        self._first = self._last = None
        self._closed = False

    def add_topic(self, name: str, type_name: str, qos: QosInfo | None = None) -> None:
        """Declare a topic before its first message (name as rosbag2 has it: leading /)."""
        qos = qos or QosInfo()
        with self._lock:
            if name in self._topics:
                return
            if type_name not in self._schemas:
                self._schemas[type_name] = self._writer.register_schema(
                    name=type_name, encoding="ros2msg",
                    data=message_definition(type_name).encode())
            channel = self._writer.register_channel(
                topic=name, message_encoding="cdr", schema_id=self._schemas[type_name],
                metadata={"offered_qos_profiles": _qos_yaml(qos)})
            self._topics[name] = _Topic(name, type_name, qos, channel)

    def write(self, topic: str, data: bytes, log_time_ns: int) -> None:
        """Append one serialized message and flush it to disk."""
        with self._lock:
            if self._closed:
                raise BagError(f"bag {self.directory} is closed")
            entry = self._topics.get(topic)
            if entry is None:
                raise BagError(f"topic {topic!r} was not added to bag {self.directory}")
            try:
                self._writer.add_message(entry.channel_id, log_time=log_time_ns, data=data,
                                         publish_time=log_time_ns, sequence=entry.count)
                self._file.flush()
            except OSError as err:
                raise BagError(f"writing bag {self.directory} failed: "
                               f"{err.strerror or err}") from err
            entry.count += 1
            self._first = log_time_ns if self._first is None else min(self._first, log_time_ns)
            self._last = log_time_ns if self._last is None else max(self._last, log_time_ns)

    def close(self) -> None:
        """Write the summary section and metadata.yaml."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._writer.finish()
                self._file.close()
                write_metadata(self.directory, [self.path.name], list(self._topics.values()),
                               self._first, self._last)
            except OSError as err:
                raise BagError(f"closing bag {self.directory} failed: "
                               f"{err.strerror or err}") from err

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_metadata(directory: Path, files: Sequence[str], topics: Sequence, first, last) -> None:
    """metadata.yaml as Jazzy's rosbag2 writes it (version 9)."""
    first = first or 0
    duration = max(0, (last or first) - first)
    count = sum(t.count for t in topics)
    info = {
        "version": ROSBAG2_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": first},
        "message_count": count,
        "topics_with_message_count": [{
            "topic_metadata": {
                "name": t.name, "type": t.type_name, "serialization_format": "cdr",
                "offered_qos_profiles": [t.qos.as_dict()],
                "type_description_hash": type_hash(t.type_name),
            },
            "message_count": t.count,
        } for t in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": list(files),
        "files": [{"path": f, "starting_time": {"nanoseconds_since_epoch": first},
                   "duration": {"nanoseconds": duration}, "message_count": count}
                  for f in files],
        "custom_data": None,
        "ros_distro": "jazzy",
    }
    text = yaml.safe_dump({"rosbag2_bagfile_information": info}, default_flow_style=False,
                          sort_keys=False)
    (Path(directory) / "metadata.yaml").write_text(text)


@dataclass(frozen=True)
class BagMessage:
    """One recorded message: topic, type, CDR bytes and log time (ns)."""

    topic: str
    type_name: str
    data: bytes
    log_time_ns: int


@dataclass
class BagContents:
    """Everything read from a bag; ``recovered`` is True when the file was cut short."""

    path: Path
    messages: list[BagMessage]
    topics: dict[str, tuple[str, str]] = field(default_factory=dict)  # name -> (type, qos)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    recovered: bool = False
    note: str = ""
    schemas: dict[str, str] = field(default_factory=dict)  # topic -> ros2msg schema text


def _mcap_file(path: Path) -> Path:
    if path.is_dir():
        files = sorted(path.glob("*.mcap"))
        if not files:
            raise BagError(f"{path} holds no .mcap file: not a bag")
        return files[0]
    if not path.is_file():
        raise BagError(f"{path} does not exist")
    return path


def read_bag(path) -> BagContents:
    """Read every message of a bag directory or .mcap file, in log-time order.

    A file without its summary (a killed recorder) is read record by record up to the first
    damaged one; ``recovered`` and ``note`` say so. Anything that is not a ros2 MCAP raises
    :class:`BagError` with a message saying what it is.
    """
    path = Path(path)
    mcap_path = _mcap_file(path)
    raw = mcap_path.read_bytes()
    if len(raw) == 0:
        raise BagError(f"{mcap_path} is empty")
    if not raw.startswith(b"\x89MCAP0\r\n"):
        raise BagError(f"{mcap_path} is not an MCAP file (bad magic bytes)")
    contents = BagContents(path, [])
    try:
        reader = make_reader(io.BytesIO(raw))
        header = reader.get_header()
        summary = reader.get_summary()
        if summary is None:
            raise McapError("no summary section")
        _check_profile(header.profile, mcap_path)
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            _collect(contents, schema, channel, message)
        for meta in reader.iter_metadata():
            contents.metadata[meta.name] = dict(meta.metadata)
    except BagError:
        raise
    except (McapError, ValueError, KeyError, EOFError, AssertionError, struct.error) as err:
        contents = _read_stream(path, raw, mcap_path, str(err))
    except Exception as err:  # noqa: BLE001  (mcap raises others on damaged or foreign data)
        contents = _read_stream(path, raw, mcap_path, f"{type(err).__name__}: {err}")
    contents.messages.sort(key=lambda m: m.log_time_ns)
    return contents


def _check_profile(profile: str, where: Path) -> None:
    if profile != "ros2":
        raise BagError(f"{where} is an MCAP file of profile {profile!r}, not a ROS 2 bag")


def _collect(contents: BagContents, schema: Schema | None, channel: Channel,
             message: Message) -> None:
    if channel.message_encoding != "cdr" or schema is None or schema.encoding != "ros2msg":
        raise BagError(f"channel {channel.topic!r} is not cdr/ros2msg: not a ROS 2 bag")
    contents.topics.setdefault(channel.topic, (schema.name,
                                               channel.metadata.get("offered_qos_profiles", "")))
    contents.schemas.setdefault(channel.topic, schema.data.decode("utf-8", "replace"))
    contents.messages.append(BagMessage(channel.topic, schema.name, message.data,
                                        message.log_time))


def _read_stream(path: Path, raw: bytes, mcap_path: Path, why: str) -> BagContents:
    contents = BagContents(path, [], recovered=True)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    damaged = ""
    try:
        for record in StreamReader(io.BytesIO(raw), skip_magic=False,
                                   emit_chunks=False).records:
            kind = type(record).__name__
            if kind == "Header":
                _check_profile(record.profile, mcap_path)
            elif kind == "Schema":
                schemas[record.id] = record
            elif kind == "Channel":
                channels[record.id] = record
            elif kind == "Message":
                channel = channels.get(record.channel_id)
                if channel is None:
                    continue
                _collect(contents, schemas.get(channel.schema_id), channel, record)
            elif kind == "Metadata":
                contents.metadata[record.name] = dict(record.metadata)
    except BagError:
        raise
    except Exception as err:  # noqa: BLE001  (any damage ends the readable part)
        damaged = f"{type(err).__name__}: {err}"
    if not contents.messages and not channels:
        raise BagError(f"{mcap_path} has no readable ROS 2 records ({damaged or why})")
    contents.note = (f"{mcap_path.name} was not closed ({why}); read "
                     f"{len(contents.messages)} messages up to "
                     f"{'the first damaged record' if damaged else 'its end'}")
    return contents


def _normalized_definition(text: str, type_name: str) -> dict[str, tuple[str, ...]]:
    """Sections of a ros2msg schema as {type: its field and constant lines}.

    Comments, blank lines and spacing are dropped, so a definition copied verbatim from the
    .msg files (as rosbag2 does) and one rewritten without comments compare equal.
    """
    sections: dict[str, list[str]] = {_short(type_name): []}
    current = sections[_short(type_name)]
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        if set(line) == {"="}:
            current = None
            continue
        if current is None and line.startswith("MSG:"):
            current = sections.setdefault(_short(line[4:].strip()), [])
            continue
        if current is None:
            current = sections.setdefault("(unnamed section)", [])
        current.append(" ".join(line.split()))
    return {k: tuple(v) for k, v in sections.items()}


def _short(type_name: str) -> str:
    return type_name.replace("/msg/", "/")


def schema_problems(contents: BagContents) -> dict[str, str]:
    """Topics whose schema does not match this system's definition -> what is wrong.

    The CDR bytes of a message can only be decoded with the definition they were written
    with; a bag whose schema text differs from the installed type (another ROS version, a
    hand-edited or forged file) would decode to garbage, so it is reported, not trusted.
    """
    problems: dict[str, str] = {}
    installed: dict[str, dict | str] = {}
    for topic, (type_name, _) in contents.topics.items():
        if type_name not in installed:
            try:
                installed[type_name] = _normalized_definition(message_definition(type_name),
                                                              type_name)
            except BagError as err:
                installed[type_name] = str(err)
        expected = installed[type_name]
        if isinstance(expected, str):
            problems[topic] = f"its type {type_name} is not installed here ({expected})"
            continue
        found = _normalized_definition(contents.schemas.get(topic, ""), type_name)
        if found != expected:
            differing = sorted(k for k in set(found) | set(expected)
                               if found.get(k) != expected.get(k))
            problems[topic] = (f"its schema text for {type_name} differs from the installed "
                               f"definition (in {', '.join(differing)})")
    return problems


def require_valid_schemas(contents: BagContents) -> None:
    """Raise :class:`BagError` when any topic's schema does not match the installed type."""
    problems = schema_problems(contents)
    if problems:
        listed = "; ".join(f"{t}: {why}" for t, why in sorted(problems.items()))
        raise BagError(f"{contents.path} cannot be decoded safely: {listed}. Replay it on a "
                       "system with the message definitions it was recorded with")


def recover_bag(src, dst) -> BagContents:
    """Rewrite what is readable of ``src`` as a valid, closed bag at ``dst``."""
    contents = read_bag(src)
    # The copy gets this system's schemas: data written with another definition must not be
    # relabelled as if it matched them.
    require_valid_schemas(contents)
    writer = BagWriter(dst, metadata=contents.metadata.get("dcnlp_planner"))
    with writer:
        for name, (type_name, qos_text) in contents.topics.items():
            writer.add_topic(name, type_name, _qos_from_yaml(qos_text))
        for m in contents.messages:
            writer.write(m.topic, m.data, m.log_time_ns)
    return contents


def _qos_from_yaml(text: str) -> QosInfo:
    try:
        items = yaml.safe_load(text) or [{}]
        item = items[0]
        return QosInfo(str(item.get("reliability", "reliable")),
                       str(item.get("durability", "volatile")), int(item.get("depth", 10)))
    except (yaml.YAMLError, AttributeError, TypeError, ValueError, IndexError):
        return QosInfo()


def bag_summary(contents: BagContents) -> dict:
    """Topics, types, counts, start and duration, like ``ros2 bag info``."""
    times = [m.log_time_ns for m in contents.messages]
    counts: dict[str, int] = {}
    for m in contents.messages:
        counts[m.topic] = counts.get(m.topic, 0) + 1
    return {
        "path": str(contents.path),
        "messages": len(contents.messages),
        "start_ns": min(times, default=0),
        "duration_s": (max(times) - min(times)) * 1e-9 if times else 0.0,
        "topics": [{"name": n, "type": t, "count": counts.get(n, 0)}
                   for n, (t, _) in sorted(contents.topics.items())],
        "recovered": contents.recovered,
        "note": contents.note,
        "schema_problems": schema_problems(contents),
        "parameters": contents.metadata.get("dcnlp_planner", {}),
    }
