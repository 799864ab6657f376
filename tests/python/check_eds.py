#!/usr/bin/env python3
"""Loads od/myohand.eds in python-canopen (an independent CANopen implementation) and checks
that every object of the declaration survives: names, types, access, defaults and limits.

Usage: check_eds.py EDS_FILE EXPECTED_JSON
EXPECTED_JSON is `myohand params --offline --json` output: what the declaration says.
"""
import json
import sys

import canopen

TYPES = {"b": 0x1, "i8": 0x2, "i16": 0x3, "i32": 0x4, "u8": 0x5, "u16": 0x6, "u32": 0x7, "vs": 0x9}
ACCESS = {"const": "const", "ro": "ro", "wo": "wo", "rw": "rw"}


def main() -> int:
    eds, expected_file = sys.argv[1], sys.argv[2]
    node_id = 16
    od = canopen.import_od(eds, node_id)
    expected = json.load(open(expected_file))
    failures = []
    for e in expected:
        idx, sub = e["index"], e["subindex"]
        try:
            obj = od[idx]
        except KeyError:
            failures.append(f"0x{idx:04X} missing")
            continue
        var = obj if isinstance(obj, canopen.objectdictionary.ODVariable) else obj[sub]
        where = f"0x{idx:04X}:{sub} ({e['name']})"
        if var.name != e["parameter_name"]:
            failures.append(f"{where}: name {var.name!r} != {e['parameter_name']!r}")
        if var.data_type != TYPES[e["type"]]:
            failures.append(f"{where}: type {var.data_type} != {e['type']}")
        if var.access_type != ACCESS[e["access"]]:
            failures.append(f"{where}: access {var.access_type} != {e['access']}")
        if e["type"] == "vs":
            if var.default != e["default_raw"]:
                failures.append(f"{where}: default {var.default!r} != {e['default_raw']!r}")
        elif var.default != e["default_raw"]:
            failures.append(f"{where}: default {var.default} != {e['default_raw']}")
        if e.get("min_raw") is not None and var.min != e["min_raw"]:
            failures.append(f"{where}: min {var.min} != {e['min_raw']}")
        if e.get("max_raw") is not None and var.max != e["max_raw"]:
            failures.append(f"{where}: max {var.max} != {e['max_raw']}")
    # The hand profile must carry its limits: a prosthetist's tool relies on them.
    for idx, sub in [(0x2000, 1), (0x2100, 1), (0x2100, 5), (0x2300, 1), (0x2500, 1)]:
        v = od[idx][sub]
        if v.min is None or v.max is None:
            failures.append(f"0x{idx:04X}:{sub} has no limits in python-canopen")
    # COB-IDs relative to the node id resolve for this node.
    if od[0x1800][1].default != 0x180 + node_id:
        failures.append(f"TPDO1 COB-ID {od[0x1800][1].default:#x} != {0x180 + node_id:#x}")
    count = len(expected)
    if failures:
        print("\n".join(failures))
        print(f"{count - len(failures)} passed, {len(failures)} failed")
        return 1
    print(f"python-canopen {canopen.__version__} loaded {len(list(od.keys()))} objects; {count} entries checked")
    return 0


if __name__ == "__main__":
    sys.exit(main())
