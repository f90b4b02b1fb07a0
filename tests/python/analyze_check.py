"""Recompute the accuracy metrics of `shoal analyze` from the MCAP log alone, with the
Python `mcap` and `mcap-ros2-support` packages (no Shoal code), following the definitions
of docs/analysis.md, and compare them with metrics.json.

    python analyze_check.py run.mcap report/metrics.json

Definitions re-implemented here: for each vehicle and model, the estimates are sorted by
stamp (stable) and only the last one logged for each stamp is kept; the error of each
estimate is its horizontal distance from the truth at its stamp, the truth linearly
interpolated between the bracketing samples (never extrapolated; not across gaps over 1 s).
"""

import bisect
import json
import math
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

MAX_TRUTH_GAP_NS = 1_000_000_000


def stamp_ns(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def dedup_keep_last(rows):
    """rows: (stamp, ...) in log order -> sorted by stamp, last per stamp."""
    rows = sorted(enumerate(rows), key=lambda r: (r[1][0], r[0]))
    out = {}
    for _, row in rows:
        out[row[0]] = row
    return [out[k] for k in sorted(out)]


def truth_at(stamps, truth, t):
    i = bisect.bisect_right(stamps, t)
    if i == 0:
        return None
    a = truth[i - 1]
    if a[0] == t:
        return a[1:]
    if i == len(truth):
        return None
    b = truth[i]
    if b[0] - a[0] > MAX_TRUTH_GAP_NS:
        return None
    w = (t - a[0]) / (b[0] - a[0])
    return tuple(a[k] + w * (b[k] - a[k]) for k in (1, 2, 3))


def main():
    log_path, metrics_path = sys.argv[1], sys.argv[2]
    truth, estimates = {}, {}
    with open(log_path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages():
            parts = channel.topic.split("/")
            if len(parts) < 5 or parts[0] != "shoal" or parts[2] != "vehicles":
                continue
            vehicle = (parts[1], parts[3])
            if parts[4] == "truth":
                p = msg.position_ned_m
                truth.setdefault(vehicle, []).append((stamp_ns(msg.header), p.x, p.y, p.z))
            elif parts[4] == "estimate":
                p = msg.odometry.pose.pose.position
                key = vehicle + (parts[5],)
                estimates.setdefault(key, []).append((stamp_ns(msg.header), p.x, p.y, p.z))

    with open(metrics_path) as f:
        metrics = json.load(f)
    checked, vehicles = 0, set()
    for v in metrics["vehicles"]:
        vehicle = (v["fleet"], v["vehicle"])
        t = dedup_keep_last(truth.get(vehicle, []))
        stamps = [r[0] for r in t]
        for m in v["models"]:
            est = dedup_keep_last(estimates.get(vehicle + (m["model"],), []))
            assert m["estimates"] == len(est), (vehicle, m["model"], m["estimates"], len(est))
            errs = []
            for e in est:
                p = truth_at(stamps, t, e[0])
                if p is not None:
                    errs.append((e[1] - p[0], e[2] - p[1]))
            acc = m["accuracy"]
            if not errs:
                assert acc is None, (vehicle, m["model"])
                continue
            n = len(errs)
            h = [math.hypot(dn, de) for dn, de in errs]
            ours = {
                "samples": n,
                "rmse_horizontal_m": math.sqrt(sum(x * x for x in h) / n),
                "mse_north_m2": sum(dn * dn for dn, _ in errs) / n,
                "mse_east_m2": sum(de * de for _, de in errs) / n,
                "max_error_m": max(h),
                "final_error_m": h[-1],
                "mean_error_m": sum(h) / n,
            }
            for name, value in ours.items():
                got = acc[name]
                assert math.isclose(got, value, rel_tol=1e-9, abs_tol=1e-12), (
                    vehicle,
                    m["model"],
                    name,
                    got,
                    value,
                )
            checked += 1
            vehicles.add(vehicle)
            print(
                f"{vehicle[1]} {m['model']}: {n} samples, RMSE {ours['rmse_horizontal_m']:.6f} m"
                f" (shoal {acc['rmse_horizontal_m']:.6f} m)"
            )
    print(f"matched {checked} models of {len(vehicles)} vehicles")


if __name__ == "__main__":
    main()
