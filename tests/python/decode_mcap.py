"""Decode every message of an MCAP file with mcap-ros2-support (schemas from the .msg text in
the file, nothing from Shoal) and compare each field with the JSON Shoal wrote."""

import json
import math
import sys

from mcap_ros2.reader import read_ros2_messages


def to_plain(value):
    """Decoded ROS 2 message -> nested dicts/lists of plain values."""
    if isinstance(value, (bytes, bytearray)):
        return list(value)
    if isinstance(value, (list, tuple)):
        return [to_plain(v) for v in value]
    if hasattr(value, "__slots__"):
        return {k: to_plain(getattr(value, k)) for k in value.__slots__}
    return value


def diff(path, got, want, out):
    if isinstance(want, dict):
        if not isinstance(got, dict) or set(got) != set(want):
            out.append(f"{path}: fields {sorted(got) if isinstance(got, dict) else got!r} != {sorted(want)}")
            return
        for k in want:
            diff(f"{path}.{k}", got[k], want[k], out)
    elif isinstance(want, list):
        if not isinstance(got, list) or len(got) != len(want):
            out.append(f"{path}: {got!r} != {want!r}")
            return
        for i, (g, w) in enumerate(zip(got, want)):
            diff(f"{path}[{i}]", g, w, out)
    elif isinstance(want, float) or isinstance(got, float):
        if not (float(got) == float(want) or (math.isnan(got) and math.isnan(want))):
            out.append(f"{path}: {got!r} != {want!r}")
    elif got != want:
        out.append(f"{path}: {got!r} != {want!r}")


def main():
    mcap_path, json_path = sys.argv[1], sys.argv[2]
    with open(json_path) as f:
        expected = json.load(f)
    seen = {topic: 0 for topic in expected}
    problems = []
    for msg in read_ros2_messages(mcap_path):
        topic = msg.channel.topic
        index = seen[topic]
        seen[topic] += 1
        diff(f"{topic}#{index}", to_plain(msg.ros_msg), expected[topic][index], problems)
    for topic, want in expected.items():
        if seen[topic] != len(want):
            problems.append(f"{topic}: decoded {seen[topic]} of {len(want)} messages")
    if problems:
        print("\n".join(problems))
        sys.exit(1)
    print(f"matched {sum(seen.values())} messages of {len(seen)} types")


if __name__ == "__main__":
    main()
