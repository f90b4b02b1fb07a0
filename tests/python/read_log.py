"""Read a Shoal MCAP log with the Python mcap + mcap-ros2-support packages only, decode every
message from the schemas in the file, and print per-topic counts and a few checks as JSON."""

import json
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def main():
    path = sys.argv[1]
    counts, first_stamp, last_stamp, late = {}, {}, {}, {}
    gravity = []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        for schema, channel, message, msg in reader.iter_decoded_messages():
            topic = channel.topic
            counts[topic] = counts.get(topic, 0) + 1
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            assert stamp == message.publish_time, (topic, stamp, message.publish_time)
            late[topic] = max(late.get(topic, 0), message.log_time - stamp)
            first_stamp.setdefault(topic, stamp)
            last_stamp[topic] = stamp
            if topic.endswith("/telemetry/imu"):
                gravity.append(msg.specific_force_body_mps2.z)
    print(
        json.dumps(
            {
                "counts": counts,
                "max_delay_ns": late,
                "channels": len(summary.channels),
                "schemas": sorted(s.name for s in summary.schemas.values()),
                "metadata": metadata,
                "mean_imu_z": sum(gravity) / len(gravity) if gravity else None,
            }
        )
    )


if __name__ == "__main__":
    main()
