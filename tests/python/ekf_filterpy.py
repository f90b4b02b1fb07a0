"""Reference run for tests/it/ekf_filterpy.rs: filterpy's KalmanFilter on a sequence of
explicit discrete predictions (F = Phi, Q = Qd per sub-step) and linear updates (z, H, R),
using filterpy's default Joseph-form update. Reads the sequence as JSON from the file named
by argv[1], prints the state and covariance after every step as JSON."""

import json
import sys

import numpy as np
from filterpy.kalman import KalmanFilter


def run_case(case):
    x0 = np.array(case["x0"], dtype=float).reshape(-1, 1)
    n = x0.shape[0]
    kf = KalmanFilter(dim_x=n, dim_z=1)
    kf.x = x0
    kf.P = np.array(case["P0"], dtype=float)
    xs, ps = [], []
    for step in case["steps"]:
        for sub in step["predict"]:
            kf.predict(F=np.array(sub["F"], dtype=float), Q=np.array(sub["Q"], dtype=float))
        upd = step["update"]
        if upd is not None:
            z = np.array(upd["z"], dtype=float).reshape(-1, 1)
            kf.dim_z = z.shape[0]  # reshape_z checks z against dim_z
            kf.update(z, R=np.array(upd["R"], dtype=float), H=np.array(upd["H"], dtype=float))
        xs.append(kf.x.ravel().tolist())
        ps.append(kf.P.tolist())
    return {"x": xs, "P": ps}


def main():
    with open(sys.argv[1], encoding="utf-8") as f:
        data = json.load(f)
    out = {"cases": [run_case(c) for c in data["cases"]]}
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main()
