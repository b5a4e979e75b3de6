#!/usr/bin/env python3
"""A robot controller for rehab-ilc in Python: a Zenoh peer that runs a training session.

It follows the station protocol of proto/README.md: it declares its liveliness token
`<prefix>/<station>/robot/<id>`, fetches the trajectory, "runs" each cycle on a plain
first-order plant (alpha [deg] -> M [Nm], y [m] -> Theta [deg], each channel
`z(k+1) = a z(k) + b u(k)` around an operating point), submits the finished cycle and goes on
with the trajectory the service answers. One cycle can be broken off mid-way (`--abort-cycle`,
`--abort-after`), as when a patient stops: it is submitted with `"aborted": true` and only the
samples that ran. Every cycle carries the force plate's reading of the plate's normal force
(`"force"` [N], one value per sample). A calibration cycle (`"calibration": true`, a new
patient's first cycle) is run at the light push a therapist asks for; the moment scales with
the plate force (docs/conventions.md section 4).

Needs the `eclipse-zenoh` package (pip install eclipse-zenoh==1.10.2, the version of the
service's zenoh crate). Example, against `rehab-ilc serve --zenoh-listen tcp/127.0.0.1:7447`:

    python3 examples/python/robot.py --connect tcp/127.0.0.1:7447 --station s1 --cycles 5 \
        --abort-cycle 3 --abort-after 30

Prints one JSON line per cycle (what was sent and how it was answered) and exits 0 when every
cycle was acknowledged, 1 on a refusal or when the service stays silent.
"""

import argparse
import json
import math
import random
import re
import socket
import sys
import time

import zenoh

# The plant: per channel, the first-order lag of the paper's nominal model (docs/conventions.md)
# sampled with the zero-order hold, around an operating point. Signs as in proto/README.md.
TS = 0.1
# time constant 0.1 s on both channels.
MOMENT_GAIN, M_OFFSET = -8.25, 2.0  # Nm per deg of alpha; the knee's moment at alpha = 0 [Nm]
FLEXION_GAIN = -255.0  # deg of Theta per m of y
Y_OP, THETA_OP = 0.692, -30.0  # operating point: y [m] and the Theta [deg] it gives
PLATE_FORCE = 1000.0  # the patient pushes the plate with a constant normal force [N]
LIGHT_FORCE = 300.0  # ... and this lightly during a calibration cycle [N]
FORCE_NOISE = 2.0  # standard deviation of the force plate's reading [N]


def first_order(u, gain, u_op, y_op):
    """`y(k) = y_op + gain (z(k) - u_op)`, `z(k+1) = a z(k) + (1 - a) u(k)`, `a = exp(-Ts/tau)`,
    at rest at `u(0)` when the cycle starts."""
    a = math.exp(-TS / 0.1)
    z, out = u[0], []
    for v in u:
        out.append(y_op + gain * (z - u_op))
        z = a * z + (1.0 - a) * v
    return out


def run_cycle(trajectory):
    """One cycle of the plant on `trajectory`: the measured M [Nm], Theta [deg] and plate
    normal force [N] (the constant push as the force plate reads it, with its noise; a light
    push on a calibration cycle, the moment scaled with it)."""
    push = LIGHT_FORCE if trajectory.get("calibration") else PLATE_FORCE
    scale = push / PLATE_FORCE
    m = first_order(trajectory["alpha"], MOMENT_GAIN * scale, 0.0, M_OFFSET * scale)
    theta = first_order(trajectory["y"], FLEXION_GAIN, Y_OP, THETA_OP)
    force = [push + random.gauss(0.0, FORCE_NOISE) for _ in trajectory["alpha"]]
    return m, theta, force


def ask(session, robot, key, payload=None, patience=30.0):
    """Queries `key` until a reply comes: ("ok", json) or ("err", json); None if silent."""
    deadline = time.monotonic() + patience
    while time.monotonic() < deadline:
        replies = session.get(key, payload=payload, attachment=robot, timeout=2.0)
        for reply in replies:
            if reply.ok is not None:
                return "ok", json.loads(reply.ok.payload.to_string())
            return "err", json.loads(reply.err.payload.to_string())
        time.sleep(0.1)  # no queryable reached (service starting or restarting): retry
    return None


def default_robot_id(station):
    """`<station>@<host name>` in the characters a robot id may hold (proto/README.md)."""
    return re.sub(r"[^A-Za-z0-9._@-]", "-", f"{station}@{socket.gethostname()}")[:64]


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--connect", required=True, help="the service's Zenoh endpoint")
    p.add_argument("--station", required=True)
    p.add_argument("--prefix", default="rehab")
    p.add_argument(
        "--robot-id",
        help="this robot's id, stable across its restarts ([A-Za-z0-9._@-], at most 64; "
        "default <station>@<host name>; under mutual TLS the certificate's common name)",
    )
    p.add_argument("--cycles", type=int, default=5)
    p.add_argument("--abort-cycle", type=int, default=0, help="break this cycle off (0: none)")
    p.add_argument("--abort-after", type=int, default=30, help="samples it runs")
    args = p.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("peer"))
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    robot = args.robot_id or default_robot_id(args.station)
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._@-]{0,63}", robot):
        print(json.dumps({"error": f"bad robot id {robot!r}"}), flush=True)
        return 1
    session = zenoh.open(conf)
    base = f"{args.prefix}/{args.station}"
    token = session.liveliness().declare_token(f"{base}/robot/{robot}")
    try:
        answer = ask(session, robot, f"{base}/trajectory")
        if answer is None or answer[0] != "ok":
            print(json.dumps({"error": "no trajectory", "answer": answer}), flush=True)
            return 1
        trajectory = answer[1]
        for _ in range(args.cycles):
            if trajectory["halt"]:
                print(json.dumps({"halted": trajectory["cycle"]}), flush=True)
                return 1
            m, theta, force = run_cycle(trajectory)
            cycle = {
                "cycle": trajectory["cycle"],
                "alpha": trajectory["alpha"],
                "y": trajectory["y"],
                "m": m,
                "theta": theta,
                "force": force,
            }
            if trajectory["cycle"] == args.abort_cycle:
                n = args.abort_after
                cycle = {k: (v[:n] if isinstance(v, list) else v) for k, v in cycle.items()}
                cycle["aborted"] = True
            answer = ask(session, robot, f"{base}/cycle", json.dumps(cycle))
            if answer is None or answer[0] != "ok":
                print(json.dumps({"error": "cycle refused", "answer": answer}), flush=True)
                return 1
            peak = max(abs(v) for v in cycle["m"])
            print(
                json.dumps(
                    {
                        "cycle": cycle["cycle"],
                        "samples": len(cycle["m"]),
                        "aborted": cycle.get("aborted", False),
                        "max_abs_m_nm": round(peak, 3),
                        "next": answer[1]["cycle"],
                    }
                ),
                flush=True,
            )
            trajectory = answer[1]
        return 0
    finally:
        token.undeclare()
        session.close()


if __name__ == "__main__":
    sys.exit(main())
