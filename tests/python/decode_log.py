"""Decodes every message of a Shoal MCAP log with the independent Python implementations
(`mcap` reader + `mcap-ros2-support` decoder, from the .msg schema text in the file) and
prints counts per schema as JSON: {"messages": n, "errors": n, "by_schema": {...}}, with
every CRC checked. Then reads the file again through its indexes (summary, chunk and message
indexes): the two halves of its log-time range must hold every message once, each on its
side of the split ("index_total", "index_split_ok")."""

import json
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def main(path):
    by_schema, errors, total = {}, 0, 0
    first_error = None
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()], validate_crcs=True)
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
        stats = reader.get_summary().statistics
        mid = (stats.message_start_time + stats.message_end_time) // 2
        before = [m.log_time for _, _, m in reader.iter_messages(ending_before=mid)]
        after = [m.log_time for _, _, m in reader.iter_messages(starting_at=mid)]
    split_ok = all(t < mid for t in before) and all(t >= mid for t in after) and before != []
    print(json.dumps({"messages": total, "errors": errors, "first_error": first_error,
                      "by_schema": by_schema, "index_total": len(before) + len(after),
                      "index_split_ok": split_ok}))


if __name__ == "__main__":
    main(sys.argv[1])
