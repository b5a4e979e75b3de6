"""CDR bytes and type hashes of the station's messages by two ROS 2 implementations independent
of rehab-ilc: rosbags (the serialiser of zenoh-ros2-sdk) and ros2-pyterfaces (cydr, with its
own RIHS01 hashing). tests/ros2.rs compares them with its own.

Reads a JSON list of messages on stdin, each {"type": "<pkg>/<msg|srv>/<Name>", "fields":
{...}} (strings as text, float64[] as lists, nested messages as objects); prints a JSON list
of {"rosbags": "<hex>", "cydr": "<hex>"} and, under "hashes", cydr's RIHS01 of each message.
"""
import json
import sys
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
from cydr import types
from ros2_pyterfaces.cydr.idl import IdlStruct
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

PKG = "rehab_ilc_interfaces"
ROOT = Path(__file__).resolve().parents[2] / "ros2" / PKG


def f64s():
    return msgspec.field(default_factory=lambda: np.empty(0, dtype=np.float64))


class Trajectory(IdlStruct):
    __idl_typename__ = f"{PKG}/msg/Trajectory"
    station: types.string = b""
    cycle: types.uint64 = np.uint64(0)
    ts: types.float64 = np.float64(0)
    alpha: types.NDArray[Any, types.Float64] = f64s()
    y: types.NDArray[Any, types.Float64] = f64s()
    halt: types.boolean = False
    calibration: types.boolean = False


class StationStatus(IdlStruct):
    __idl_typename__ = f"{PKG}/msg/StationStatus"
    station: types.string = b""
    patient: types.string = b""
    cycle: types.uint64 = np.uint64(0)
    law: types.string = b""
    state: types.string = b""
    robot_online: types.boolean = False
    robot: types.string = b""
    alarm_signal: types.string = b""
    alarms: types.NDArray[Any, types.Bytes] = msgspec.field(
        default_factory=lambda: np.empty(0, dtype=np.bytes_))
    aborted_cycles: types.uint64 = np.uint64(0)
    calibrating: types.boolean = False
    hold: types.string = b""
    rest_until: types.float64 = np.float64(0)
    json: types.string = b""


class SubmitCycle_Request(IdlStruct):
    __idl_typename__ = f"{PKG}/srv/SubmitCycle_Request"
    robot: types.string = b""
    cycle: types.uint64 = np.uint64(0)
    alpha: types.NDArray[Any, types.Float64] = f64s()
    y: types.NDArray[Any, types.Float64] = f64s()
    m: types.NDArray[Any, types.Float64] = f64s()
    theta: types.NDArray[Any, types.Float64] = f64s()
    aborted: types.boolean = False
    force: types.NDArray[Any, types.Float64] = f64s()


class SubmitCycle_Response(IdlStruct):
    __idl_typename__ = f"{PKG}/srv/SubmitCycle_Response"
    accepted: types.boolean = False
    error_code: types.string = b""
    error_message: types.string = b""
    expected_cycle: types.uint64 = np.uint64(0)
    trajectory: Trajectory = msgspec.field(default_factory=Trajectory)


CYDR = {c.__idl_typename__: c for c in (Trajectory, StationStatus, SubmitCycle_Request,
                                        SubmitCycle_Response)}


def rosbags_store():
    store = get_typestore(Stores.EMPTY)
    for path in sorted((ROOT / "msg").glob("*.msg")):
        store.register(get_types_from_msg(path.read_text(), f"{PKG}/msg/{path.stem}"))
    for path in sorted((ROOT / "srv").glob("*.srv")):
        request, response = path.read_text().split("\n---\n")
        for half, text in (("Request", request), ("Response", response)):
            store.register(get_types_from_msg(text, f"{PKG}/msg/{path.stem}_{half}"))
    return store


def rosbags_value(store, type_name, fields):
    cls = store.types[type_name]
    kwargs = {}
    for name, value in fields.items():
        if isinstance(value, dict):
            value = rosbags_value(store, f"{PKG}/msg/Trajectory", value)
        elif isinstance(value, list) and (not value or isinstance(value[0], float)):
            value = np.asarray(value, dtype=np.float64)
        kwargs[name] = value
    return cls(**kwargs)


def cydr_value(cls, fields):
    kwargs = {}
    for name, value in fields.items():
        if isinstance(value, dict):
            value = cydr_value(Trajectory, value)
        elif isinstance(value, str):
            value = value.encode()
        elif isinstance(value, bool):
            pass
        elif isinstance(value, int):
            value = np.uint64(value)
        elif isinstance(value, float):
            value = np.float64(value)
        elif isinstance(value, list) and value and isinstance(value[0], str):
            value = np.array([v.encode() for v in value], dtype=np.bytes_)
        elif isinstance(value, list):
            value = np.asarray(value, dtype=np.float64)
        kwargs[name] = value
    return cls(**kwargs)


def main():
    store = rosbags_store()
    out = []
    for item in json.load(sys.stdin):
        name = item["type"]
        bags_name = name.replace("/srv/", "/msg/")
        bags = store.serialize_cdr(rosbags_value(store, bags_name, item["fields"]), bags_name)
        cydr = cydr_value(CYDR[name], item["fields"]).serialize()
        out.append({"rosbags": bytes(bags).hex(), "cydr": bytes(cydr).hex()})
    hashes = {}
    for name, cls in CYDR.items():
        try:
            hashes[name] = cls.hash_rihs01()
        except ValueError:
            pass  # cydr's schema has no string arrays (StationStatus.alarms)
    print(json.dumps({"vectors": out, "hashes": hashes}))


if __name__ == "__main__":
    main()
