"""Record ROS 2 messages to an MCAP file that Foxglove opens, without rosbag2.

``McapRecorder(path)`` writes each message as rclpy serialises it (CDR, exactly the bytes
that cross DDS) on a topic of its own, with the ROS 2 message definition that Foxglove and
``mcap_ros2`` need to decode it (the .msg text of the type and of every type it uses, in
rosbag2's format). Action parts (``ExecuteSkill_Goal``, ``..._Result``, ``..._Feedback``)
are recorded as the messages they are.

    with McapRecorder('runs/graph/demo.mcap') as rec:
        rec.write('/ocm/scene', scene_msg, stamp_ns)

View: open the file in Foxglove (File > Open local file), or read it back with
``mcap_ros2.reader.read_ros2_messages``.
"""
from __future__ import annotations

from pathlib import Path
import re
import time
from typing import Any

PRIMITIVES = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
              'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'}
SEPARATOR = '=' * 80


def datatype_of(message: Any) -> str:
    """``'pkg/msg/Type'`` (or ``'pkg/action/Name_Goal'``) of an rclpy message object."""
    cls = type(message)
    package, kind = cls.__module__.split('.')[:2]
    return f'{package}/{kind}/{cls.__name__}'


def _interface_text(datatype: str) -> str:
    """The .msg text of a type, from its package's share folder (ament index)."""
    from ament_index_python.packages import get_package_share_directory

    package, kind, name = datatype.split('/')
    share = Path(get_package_share_directory(package))
    if kind in ('msg',):
        return (share / 'msg' / f'{name}.msg').read_text()
    base, part = name.rsplit('_', 1)
    sections = (share / kind / f'{base}.{kind}').read_text().split('\n---\n')
    order = {'action': ('Goal', 'Result', 'Feedback'), 'srv': ('Request', 'Response')}[kind]
    return sections[order.index(part)]


def _field_types(text: str, package: str) -> list[str]:
    """Complex types used by the fields of a .msg text, as ``pkg/msg/Type``."""
    found = []
    for line in text.splitlines():
        line = line.split('#', 1)[0].strip()
        if not line:
            continue
        # 'TYPE name', 'TYPE[] name', 'TYPE[<=N] name', 'string<=N name'; constants are
        # primitive ('TYPE NAME = VALUE') and skipped with the primitives.
        base = re.sub(r'(\[[^\]]*\]|<=\d+)+$', '', line.split()[0])
        if base in PRIMITIVES:
            continue
        if base == 'Header':
            base = 'std_msgs/Header'
        if '/' not in base:
            base = f'{package}/{base}'
        pkg, *rest = base.split('/')
        found.append(f'{pkg}/msg/{rest[-1]}')
    return found


def message_definition(datatype: str) -> str:
    """The ROS 2 message definition of ``datatype`` with its dependencies (rosbag2 style:
    the type's own text, then one ``MSG: pkg/msg/Type`` block per type used)."""
    main = _interface_text(datatype)
    package = datatype.split('/')[0]
    blocks, seen = [], set()
    pending = _field_types(main, package)
    while pending:
        dep = pending.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        text = _interface_text(dep)
        blocks.append(f'{SEPARATOR}\nMSG: {dep}\n{text}')
        pending.extend(_field_types(text, dep.split('/')[0]))
    return '\n'.join([main, *blocks])


class McapRecorder:
    """Append ROS 2 messages to an MCAP file (zstd-compressed chunks, ROS 2 profile)."""

    def __init__(self, path) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, 'wb')
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile='ros2', library='ocm_ros.recorder')
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence = 0
        self.count = 0

    def write(self, topic: str, message: Any, stamp_ns: int | None = None) -> None:
        """Record ``message`` on ``topic`` at ``stamp_ns`` (default: now, wall clock)."""
        from rclpy.serialization import serialize_message

        datatype = datatype_of(message)
        schema = self._schemas.get(datatype)
        if schema is None:
            schema = self._writer.register_schema(
                name=datatype, encoding='ros2msg',
                data=message_definition(datatype).encode())
            self._schemas[datatype] = schema
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._writer.register_channel(topic=topic, message_encoding='cdr',
                                                    schema_id=schema)
            self._channels[topic] = channel
        stamp = time.time_ns() if stamp_ns is None else int(stamp_ns)
        self._sequence += 1
        self._writer.add_message(channel_id=channel, log_time=stamp, publish_time=stamp,
                                 sequence=self._sequence, data=serialize_message(message))
        self.count += 1

    def close(self) -> None:
        if self._file is not None:
            self._writer.finish()
            self._file.close()
            self._file = None

    def __enter__(self) -> 'McapRecorder':
        return self

    def __exit__(self, *exc) -> None:
        self.close()
