#!/usr/bin/env python3
"""A DCF profile through python-canopen (an independent CANopen implementation), both ways:
reads the DCF `myohand profile export` wrote, checks the configured values it finds, sets new
ones and writes the DCF back with python-canopen's own exporter.

Usage: dcf_roundtrip.py IN_DCF OUT_DCF NODE_ID CHECK... -- SET...
CHECK and SET are INDEX:SUB=VALUE (hex index and sub, decimal value): CHECK is a value the
DCF must carry, SET a value to configure in the DCF written.
"""
import sys

import canopen


def key(spec):
    where, value = spec.split("=")
    index, sub = where.split(":")
    return int(index, 16), int(sub, 16), int(value)


def var(od, index, sub):
    obj = od[index]
    return obj if isinstance(obj, canopen.objectdictionary.ODVariable) else obj[sub]


def main() -> int:
    src, dst, node = sys.argv[1], sys.argv[2], int(sys.argv[3])
    rest = sys.argv[4:]
    split = rest.index("--")
    checks, sets = rest[:split], rest[split + 1:]
    od = canopen.import_od(src, node)
    failures = []
    if od.node_id != node:
        failures.append(f"DeviceComissioning NodeID: {od.node_id}, not {node}")
    for spec in checks:
        index, sub, want = key(spec)
        got = var(od, index, sub).value
        if got != want:
            failures.append(f"0x{index:04X}:{sub}: ParameterValue {got!r}, expected {want}")
    for spec in sets:
        index, sub, value = key(spec)
        v = var(od, index, sub)
        v.value = value
        v.value_raw = None
    with open(dst, "w") as out:
        canopen.objectdictionary.eds.export_dcf(od, out)
    for f in failures:
        print("FAIL", f)
    print(f"{len(checks)} values checked, {len(sets)} set")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
