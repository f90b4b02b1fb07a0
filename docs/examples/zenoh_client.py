"""A minimal Shoal client in Python, written from docs/protocol.md alone.

It publishes IMU samples for one vehicle and decodes the first IMU sample it receives from
another vehicle of the same fleet, printing it as JSON. Needs only `eclipse-zenoh`.

    python zenoh_client.py --connect tcp/127.0.0.1:7447 --fleet demo --vehicle py1 --listen rov1
"""

import argparse
import json
import struct
import sys
import time

import zenoh

ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR, little endian


class CdrWriter:
    """Little-endian CDR; alignment counts from the end of the 4-byte header."""

    def __init__(self):
        self.body = bytearray()

    def _put(self, fmt, size, *values):
        self.body += b"\x00" * (-len(self.body) % size)  # align to the value's size
        self.body += struct.pack("<" + fmt, *values)

    def u32(self, v):
        self._put("I", 4, v)

    def i32(self, v):
        self._put("i", 4, v)

    def f64(self, *vs):
        for v in vs:
            self._put("d", 8, v)

    def boolean(self, v):
        self._put("?", 1, v)

    def payload(self):
        return ENCAPSULATION + bytes(self.body)


class CdrReader:
    def __init__(self, payload):
        if payload[:2] != ENCAPSULATION[:2]:
            raise ValueError(f"not little-endian CDR: header {payload[:4].hex()}")
        self.body, self.pos = payload[4:], 0

    def _get(self, fmt, size):
        self.pos += -self.pos % size
        (value,) = struct.unpack_from("<" + fmt, self.body, self.pos)
        self.pos += size
        return value

    def u32(self):
        return self._get("I", 4)

    def i32(self):
        return self._get("i", 4)

    def f64(self):
        return self._get("d", 8)

    def boolean(self):
        return self._get("?", 1)


def encode_imu(stamp_ns, seq, specific_force, angular_rate, ned_from_body=None):
    """shoal_msgs/Imu: MsgHeader, specific force (m/s^2), angular rate (rad/s), attitude."""
    w = CdrWriter()
    w.i32(stamp_ns // 1_000_000_000)  # header.stamp.sec
    w.u32(stamp_ns % 1_000_000_000)  # header.stamp.nanosec
    w.u32(seq)  # header.seq
    w.f64(*specific_force)
    w.f64(*angular_rate)
    w.boolean(ned_from_body is not None)
    w.f64(*(ned_from_body or (0.0, 0.0, 0.0, 1.0)))  # x, y, z, w
    return w.payload()


def decode_imu(payload):
    r = CdrReader(payload)
    sec, nanosec, seq = r.i32(), r.u32(), r.u32()
    msg = {
        "stamp_ns": sec * 1_000_000_000 + nanosec,
        "seq": seq,
        "specific_force_body_mps2": [r.f64(), r.f64(), r.f64()],
        "angular_rate_body_radps": [r.f64(), r.f64(), r.f64()],
        "has_orientation": r.boolean(),
        "ned_from_body": [r.f64(), r.f64(), r.f64(), r.f64()],
    }
    if len(r.body) - r.pos > 3:
        raise ValueError("trailing bytes")
    return msg


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True, help="Zenoh endpoint, e.g. tcp/127.0.0.1:7447")
    ap.add_argument("--fleet", default="demo")
    ap.add_argument("--vehicle", default="py1", help="id this client publishes as")
    ap.add_argument("--listen", default="*", help="vehicle whose IMU samples to decode")
    ap.add_argument("--timeout", type=float, default=20.0)
    args = ap.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)

    own_key = f"shoal/{args.fleet}/vehicles/{args.vehicle}/telemetry/imu"
    listen_key = f"shoal/{args.fleet}/vehicles/{args.listen}/telemetry/imu"
    received = []

    def on_sample(sample):
        if str(sample.key_expr) != own_key and not received:
            received.append((str(sample.key_expr), decode_imu(sample.payload.to_bytes())))

    subscriber = session.declare_subscriber(listen_key, on_sample)
    # A declared key expression, not a publisher (docs/protocol.md, "Routing cost"); telemetry
    # must not be dropped under load: block (Zenoh defaults to DROP for puts).
    own = session.declare_keyexpr(own_key)
    block = zenoh.CongestionControl.BLOCK
    deadline = time.monotonic() + args.timeout
    seq, after = 0, 0
    # Publish at 10 Hz until a sample from the other side has arrived, then three more, so
    # that the other side surely got ours too.
    while time.monotonic() < deadline and after < 3:
        stamp_ns = 12_500_000_000 + seq * 100_000_000
        imu = encode_imu(stamp_ns, seq, (0.25, -0.5, -9.80665), (0.01, -0.02, 0.3))
        session.put(own, imu, congestion_control=block)
        seq += 1
        after += 1 if received else 0
        time.sleep(0.1)
    subscriber.undeclare()
    session.close()
    if not received:
        print("no IMU sample received", file=sys.stderr)
        sys.exit(1)
    key, msg = received[0]
    print(json.dumps({"key": key, "imu": msg}))


if __name__ == "__main__":
    main()
