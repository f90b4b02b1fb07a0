"""Decodes every message of a Shoal MCAP log with the independent Python implementations
(`mcap` reader + `mcap-ros2-support` decoder, from the .msg schema text in the file) and
prints counts per schema as JSON: {"messages": n, "errors": n, "by_schema": {...}}."""

import json
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def main(path):
    by_schema, errors, total = {}, 0, 0
    first_error = None
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            total += 1
            by_schema[schema.name] = by_schema.get(schema.name, 0) + 1
            # Touch the header of every message: the decode must have produced real fields.
            try:
                stamp = decoded.header.stamp
                if not (0 <= stamp.nanosec < 1_000_000_000):
                    raise ValueError(f"bad nanosec {stamp.nanosec}")
                if schema.name == "shoal_msgs/msg/Estimate":
                    if not decoded.odometry.child_frame_id.endswith("/base_link"):
                        raise ValueError("bad child frame")
            except Exception as e:  # noqa: BLE001 - reported, not raised
                errors += 1
                first_error = first_error or f"{channel.topic}: {e}"
    print(json.dumps({"messages": total, "errors": errors, "first_error": first_error,
                      "by_schema": by_schema}))


if __name__ == "__main__":
    main(sys.argv[1])
