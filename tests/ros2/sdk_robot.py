"""A ROS 2 robot controller written with zenoh-ros2-sdk (PyPI), an implementation of ROS 2
over Zenoh independent of rehab-ilc: it computes the type hashes from the interface package's
own files, queries as rmw_zenoh does (target ALL_COMPLETE, consolidation NONE, the 33-byte
attachment) and declares the node and client tokens. tests/ros2.rs runs it against
`rehab-ilc serve` with [ros2] and checks what it prints (one JSON object per line).

Steps: the service in the ROS graph; a session of N cycles through the two services on the
plant of examples/python/robot.py; a wrong cycle; a second robot; the status topic, live and
latched (a late subscriber, as rmw_zenoh subscribes with durability transient_local); a
hazard (a NaN moment).
"""
import argparse
import json
import math
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "examples" / "python"))
from robot import run_cycle  # noqa: E402  the plant of the plain-key example

from zenoh_ros2_sdk import (  # noqa: E402
    ROS2ServiceClient,
    ROS2Subscriber,
    get_registry,
    get_service_names_and_types,
)

PKG = "rehab_ilc_interfaces"


def emit(step, **fields):
    print(json.dumps({"step": step, **fields}), flush=True)


def arrays(**kw):
    return {k: np.asarray(v, dtype=np.float64) for k, v in kw.items()}


class Robot:
    """The two service clients of one robot node."""

    def __init__(self, args, node):
        base = f"{args.namespace.rstrip('/')}/{args.station}"
        common = dict(node_name=node, router_ip=args.host, router_port=args.port,
                      domain_id=args.domain, timeout=10.0)
        self.node = node
        self.get = ROS2ServiceClient(f"{base}/get_trajectory", f"{PKG}/srv/GetTrajectory", **common)
        self.submit = ROS2ServiceClient(f"{base}/submit_cycle", f"{PKG}/srv/SubmitCycle", **common)

    def trajectory(self):
        return reply(self.get.call(robot=self.node))

    def first_trajectory(self, deadline):
        """The first trajectory, once the station serves this robot (its client token takes a
        moment to reach the station; a call before the service is known gets no answer)."""
        while True:
            r = self.get.call(robot=self.node)
            if r is not None and r.accepted:
                return reply(r)
            if time.time() > deadline:
                return reply(r)
            time.sleep(0.2)

    def send(self, cycle, m, theta, alpha, y, force, aborted=False):
        r = self.submit.call(robot=self.node, cycle=cycle, aborted=aborted,
                             **arrays(alpha=alpha, y=y, m=m, theta=theta, force=force))
        return reply(r)

    def close(self):
        self.get.close()
        self.submit.close()


def wait_for_service(args, name, deadline):
    """The services of the ROS graph once `name` is among them (or the deadline passed), as
    `ros2 service list` finds them: by the servers' liveliness tokens."""
    services = {}
    while time.time() < deadline:
        services = dict(get_service_names_and_types(router_ip=args.host, router_port=args.port,
                                                    domain_id=args.domain))
        if name in services:
            break
        time.sleep(0.2)
    return services


def reply(r):
    if r is None:
        raise SystemExit("no response (timeout)")
    t = r.trajectory
    return {
        "accepted": bool(r.accepted), "error_code": r.error_code,
        "error_message": r.error_message, "expected_cycle": int(r.expected_cycle),
        "trajectory": {"station": t.station, "cycle": int(t.cycle), "ts": float(t.ts),
                       "alpha": [float(v) for v in t.alpha], "y": [float(v) for v in t.y],
                       "halt": bool(t.halt), "calibration": bool(t.calibration)},
    }


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--domain", type=int, default=0)
    p.add_argument("--namespace", default="/rehab")
    p.add_argument("--station", default="station_1")
    p.add_argument("--cycles", type=int, default=10)
    p.add_argument("--robot", default="kuka_1")
    p.add_argument("--confined", metavar="OTHER_STATION",
                   help="run the cycles, then call OTHER_STATION's get_trajectory, which the "
                        "router's access control must not let through")
    args = p.parse_args()
    if args.confined:
        get_registry(str(ROOT / "ros2"))
        return confined(args)
    # the interface package's own files (the SDK reads <dir>/<package>/{msg,srv}/...)
    get_registry(str(ROOT / "ros2"))
    base = f"{args.namespace.rstrip('/')}/{args.station}"

    received = []
    live = threading.Event()

    def on_status(msg):
        received.append(msg)
        live.set()

    status_sub = ROS2Subscriber(f"{base}/status", f"{PKG}/msg/StationStatus", on_status,
                                node_name="ward_monitor", router_ip=args.host,
                                router_port=args.port, domain_id=args.domain)
    robot = Robot(args, "kuka_1")

    deadline = time.time() + 30
    services = wait_for_service(args, f"{base}/submit_cycle", deadline)
    emit("graph", services={k: v for k, v in services.items() if k.startswith(base)})

    # the robot's client token reaches the station: it serves kuka_1
    first = robot.first_trajectory(deadline)
    emit("first", **first)

    t = first["trajectory"]
    last = None
    for _ in range(args.cycles):
        m, theta, force = run_cycle(t)
        answer = robot.send(t["cycle"], m, theta, t["alpha"], t["y"], force)
        emit("cycle", cycle=t["cycle"], samples=len(t["alpha"]), calibration=t["calibration"],
             accepted=answer["accepted"], error_code=answer["error_code"],
             next=answer["trajectory"]["cycle"], halt=answer["trajectory"]["halt"],
             max_abs_m=max(abs(v) for v in m))
        last = (t, m, theta, force)
        if not answer["accepted"]:
            break
        t = answer["trajectory"]

    # a wrong cycle: refused in the response, nothing changes
    lt, m, theta, force = last
    wrong = robot.send(t["cycle"] + 5, m, theta, lt["alpha"], lt["y"], force)
    emit("wrong_cycle", **{k: wrong[k] for k in ("accepted", "error_code", "expected_cycle")})
    again = robot.trajectory()
    emit("after_wrong", accepted=again["accepted"], cycle=again["trajectory"]["cycle"])

    # a second robot: refused while kuka_1 is served
    second = Robot(args, "kuka_2")
    time.sleep(0.5)
    busy = second.trajectory()
    emit("second_robot", **{k: busy[k] for k in ("accepted", "error_code")})
    second.close()

    # the status topic: live, and latched for a subscriber that comes late
    live.wait(5)
    s = received[-1] if received else None
    emit("status_live", count=len(received),
         cycle=int(s.cycle) if s else None, robot=s.robot if s else None,
         state=s.state if s else None, station=s.station if s else None)
    emit("status_latched", **late_status(args, base, status_sub))

    # a hazard: a moment that is not finite halts the station; the reply is the halt pose
    m, theta, force = run_cycle(t)
    m[3] = math.nan
    hazard = robot.send(t["cycle"], m, theta, t["alpha"], t["y"], force)
    emit("hazard", accepted=hazard["accepted"], halt=hazard["trajectory"]["halt"],
         cycle=hazard["trajectory"]["cycle"])
    halted = robot.trajectory()
    emit("after_hazard", accepted=halted["accepted"], halt=halted["trajectory"]["halt"])
    robot.close()
    status_sub.close()


def confined(args):
    """Cycles on the robot's own station, then a call of another station's service (through
    the clinic's router: its access control drops it, so no response comes)."""
    robot = Robot(args, args.robot)
    deadline = time.time() + 30
    base = f"{args.namespace.rstrip('/')}/{args.station}"
    wait_for_service(args, f"{base}/get_trajectory", deadline)
    t = robot.first_trajectory(deadline)["trajectory"]
    for _ in range(args.cycles):
        m, theta, force = run_cycle(t)
        answer = robot.send(t["cycle"], m, theta, t["alpha"], t["y"], force)
        emit("cycle", cycle=t["cycle"], accepted=answer["accepted"],
             next=answer["trajectory"]["cycle"])
        t = answer["trajectory"]
    other = ROS2ServiceClient(
        f"{args.namespace.rstrip('/')}/{args.confined}/get_trajectory",
        f"{PKG}/srv/GetTrajectory", node_name=args.robot, router_ip=args.host,
        router_port=args.port, domain_id=args.domain, timeout=3.0)
    emit("other_station", answered=other.call(robot=args.robot) is not None)


def late_status(args, base, status_sub):
    """The last status as a subscriber opened now gets it: rmw_zenoh's transient_local
    subscription is zenoh-ext's AdvancedSubscriber with history (here from eclipse-zenoh)."""
    import zenoh
    import zenoh.ext

    session = status_sub.session_mgr.session
    key = status_sub.keyexpr
    got = []
    done = threading.Event()

    def on_sample(sample):
        got.append(sample.payload.to_bytes())
        done.set()

    sub = zenoh.ext.declare_advanced_subscriber(
        session, key, on_sample,
        history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1))
    done.wait(10)
    sub.undeclare()
    if not got:
        return {"count": 0}
    msg = status_sub.session_mgr.store.deserialize_cdr(got[-1], f"{PKG}/msg/StationStatus")
    full = json.loads(msg.json)
    return {"count": len(got), "cycle": int(msg.cycle), "state": msg.state,
            "json_cycle": full["cycle"], "robot_online": bool(msg.robot_online)}


if __name__ == "__main__":
    code = 0
    try:
        main()
    except SystemExit as e:
        print(f"sdk_robot.py: {e}", file=sys.stderr)
        code = 1
    except Exception:
        import traceback
        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)  # without waiting for the Zenoh session's threads
