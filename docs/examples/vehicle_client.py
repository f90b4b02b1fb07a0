"""A vehicle agent in Python, written from docs/protocol.md alone: it publishes the telemetry
of a vehicle holding station (IMU, DVL, depth, heading, thrusters, acoustic fixes) and prints
the first estimate of each model the Shoal estimator publishes for it, as JSON lines.
Needs only `eclipse-zenoh`.

    python vehicle_client.py --connect tcp/127.0.0.1:7447 --fleet demo --vehicle py-auv
"""

import argparse
import json
import math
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
        self.body += b"\x00" * (-len(self.body) % size)
        self.body += struct.pack("<" + fmt, *values)

    def header(self, stamp_ns, seq):  # shoal_msgs/MsgHeader
        self._put("i", 4, stamp_ns // 1_000_000_000)
        self._put("I", 4, stamp_ns % 1_000_000_000)
        self._put("I", 4, seq)

    def f64(self, *vs):
        for v in vs:
            self._put("d", 8, v)

    def u8(self, v):
        self._put("B", 1, v)

    def boolean(self, v):
        self._put("?", 1, v)

    def f64_seq(self, vs):  # unbounded sequence: u32 length, then the elements
        self._put("I", 4, len(vs))
        self.f64(*vs)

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

    def string(self):  # u32 length including the NUL, then the bytes
        n = self.u32()
        s = self.body[self.pos : self.pos + n - 1].decode()
        self.pos += n
        return s


def decode_estimate(payload):
    """shoal_msgs/Estimate up to the pose: header, model, nav_msgs/Odometry header, child
    frame, pose position (north, east, down) and orientation (x, y, z, w)."""
    r = CdrReader(payload)
    sec, nanosec, seq = r.i32(), r.u32(), r.u32()
    model = r.string()
    r.i32(), r.u32()  # odometry.header.stamp
    frame_id = r.string()
    child_frame_id = r.string()
    position = [r.f64(), r.f64(), r.f64()]
    qx, qy, qz, qw = r.f64(), r.f64(), r.f64(), r.f64()
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return {
        "stamp_ns": sec * 1_000_000_000 + nanosec,
        "seq": seq,
        "model": model,
        "frame_id": frame_id,
        "child_frame_id": child_frame_id,
        "position_ned_m": position,
        "yaw_rad": yaw,
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True, help="Zenoh endpoint, e.g. tcp/127.0.0.1:7447")
    ap.add_argument("--fleet", default="demo")
    ap.add_argument("--vehicle", default="py-auv")
    ap.add_argument("--north", type=float, default=10.0)
    ap.add_argument("--east", type=float, default=20.0)
    ap.add_argument("--depth", type=float, default=5.0)
    ap.add_argument("--yaw", type=float, default=0.5)
    ap.add_argument("--models", type=int, default=2, help="estimates to wait for (one per model)")
    ap.add_argument("--timeout", type=float, default=30.0)
    args = ap.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)

    base = f"shoal/{args.fleet}/vehicles/{args.vehicle}"
    estimates = {}

    def on_estimate(sample):
        est = decode_estimate(sample.payload.to_bytes())
        estimates.setdefault(est["model"], est)

    subscriber = session.declare_subscriber(f"{base}/estimate/*", on_estimate)
    # Declared key expressions (routed by cached routes), not publishers: a publisher's
    # declaration drops the session's cached routes (docs/protocol.md, "Routing cost").
    keys = {
        kind: session.declare_keyexpr(f"{base}/telemetry/{kind}")
        for kind in ("imu", "dvl", "depth", "heading", "fix", "thrusters")
    }
    seqs = dict.fromkeys(keys, 0)
    # Telemetry must not be dropped under load: block (Zenoh defaults to DROP for puts).
    block = zenoh.CongestionControl.BLOCK

    def put(kind, stamp_ns, fill):
        w = CdrWriter()
        w.header(stamp_ns, seqs[kind])
        fill(w)
        session.put(keys[kind], w.payload(), congestion_control=block)
        seqs[kind] += 1

    time.sleep(1.0)  # let the subscriptions propagate
    step_ns = 20_000_000  # 50 Hz IMU clock
    stamp_ns = 1_000_000_000
    deadline = time.monotonic() + args.timeout
    step = 0
    while time.monotonic() < deadline and len(estimates) < args.models:
        # Level and still: the accelerometer senses (0, 0, -g) (docs/protocol.md, IMU).
        put("imu", stamp_ns, lambda w: (w.f64(0.0, 0.0, -9.80665), w.f64(0.0, 0.0, 0.0),
                                        w.boolean(False), w.f64(0.0, 0.0, 0.0, 1.0)))
        if step % 7 == 0:
            put("dvl", stamp_ns, lambda w: (w.f64(0.0, 0.0, 0.0), w.boolean(True), w.f64(0.01)))
        if step % 5 == 0:
            pressure_pa = 101_325.0 + 1025.0 * 9.80665 * args.depth
            put("depth", stamp_ns, lambda w: w.f64(pressure_pa, args.depth, 0.05))
            put("heading", stamp_ns, lambda w: w.f64(args.yaw, 0.01))
            put("thrusters", stamp_ns, lambda w: (w.f64_seq([0.0] * 8), w.f64_seq([])))
        if step % 50 == 0:
            cov = [0.25, 0, 0, 0, 0.25, 0, 0, 0, 0.25]
            put("fix", stamp_ns, lambda w: (w.u8(0), w.f64(args.north, args.east, args.depth),
                                            w.f64(*cov)))
        stamp_ns += step_ns
        step += 1
        if step % 50 == 0:
            time.sleep(0.05)  # about 20 simulated seconds per wall second
    subscriber.undeclare()
    session.close()
    if len(estimates) < args.models:
        print(f"only {len(estimates)} of {args.models} models answered", file=sys.stderr)
        sys.exit(1)
    for model in sorted(estimates):
        print(json.dumps(estimates[model]))


if __name__ == "__main__":
    main()
