"""Type hashes of a ROS 2 interface package by rosidl's own generator (from PyPI).

Usage: type_hashes.py PACKAGE_DIR -> prints {"<type name>": "RIHS01_...", ...} as JSON.

Converts the package's .msg and .srv files to IDL with rosidl_adapter, then runs
rosidl_generator_type_description over them with the installed service_msgs and
builtin_interfaces descriptions, as colcon would. tests/ros2.rs compares the result with
the hashes rehab-ilc computes itself.
"""
import json
import sys
import tempfile
from pathlib import Path

import rosidl_adapter.msg
import rosidl_adapter.srv
import rosidl_generator_type_description as td


def main() -> None:
    package_dir = Path(sys.argv[1]).resolve()
    package = package_dir.name
    out_stream, sys.stdout = sys.stdout, sys.stderr  # the adapter reports on stdout
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        idl_dir = tmp / "idl"
        tuples = []
        for kind, convert in (("msg", rosidl_adapter.msg.convert_msg_to_idl),
                              ("srv", rosidl_adapter.srv.convert_srv_to_idl)):
            for source in sorted((package_dir / kind).glob(f"*.{kind}")):
                idl = convert(package_dir, package, source.relative_to(package_dir),
                              idl_dir / kind)
                tuples.append(f"{idl_dir}:{idl.relative_to(idl_dir)}")
        # the wheels install their descriptions under <prefix>/share/<package>
        includes = [
            f"{dep}:{Path(sys.prefix) / 'share' / dep}"
            for dep in ("service_msgs", "builtin_interfaces")
        ]
        args = tmp / "args.json"
        out = tmp / "out"
        args.write_text(json.dumps({
            "package_name": package,
            "output_dir": str(out),
            "idl_tuples": tuples,
            "include_paths": includes,
        }))
        hashes = {}
        for path in td.generate_type_hash(str(args)):
            for entry in json.loads(Path(path).read_text())["type_hashes"]:
                hashes[entry["type_name"]] = entry["hash_string"]
    sys.stdout = out_stream
    print(json.dumps(hashes, indent=1, sort_keys=True))


if __name__ == "__main__":
    main()
