#!/usr/bin/env python3
"""Safety and robustness of the simulated hand over real SocketCAN (run inside tools/vcan-vm).

Usage: vcan_checks.py {malformed|command-timeout|heartbeat-loss} [--channel vcan0]
Exit 0 when the check holds; a message says what failed.
"""
import argparse
import subprocess
import sys
import time

import can

NODE = 16


def frames(bus, seconds):
    end = time.time() + seconds
    out = []
    while time.time() < end:
        m = bus.recv(timeout=0.05)
        if m is not None:
            out.append(m)
    return out


def sdo_read(bus, index, sub):
    bus.send(can.Message(arbitration_id=0x600 + NODE, data=[0x40, index & 0xFF, index >> 8, sub, 0, 0, 0, 0], is_extended_id=False))
    for m in frames(bus, 0.5):
        if m.arbitration_id == 0x580 + NODE:
            return bytes(m.data)
    return None


def malformed(bus, channel):
    # Malformed frames injected by can-utils' cansend: a 2-byte SDO request, a 3-byte NMT
    # start, a remote SDO frame, an extended-id frame on the SDO id. None is answered, none
    # changes the hand's state (its heartbeat keeps saying pre-operational, 0x7F).
    for f in ["610#4017", "000#0110FF", "610#R", "00000610#4017100000000000"]:
        subprocess.run(["cansend", channel, f], check=True)
    got = frames(bus, 1.5)
    answers = [m for m in got if m.arbitration_id == 0x580 + NODE]
    assert not answers, f"answered a malformed frame: {answers}"
    hb = [m.data[0] for m in got if m.arbitration_id == 0x700 + NODE]
    assert hb and all(s == 0x7F for s in hb), f"state changed: heartbeats {hb}"
    r = sdo_read(bus, 0x1017, 0)
    assert r is not None and r[0] == 0x4B, f"the hand no longer answers a valid request: {r}"


def command_timeout(bus, channel):
    # Operational, one close command by RPDO1, then silence: within the 300 ms command
    # timeout (plus a tick) the hand stops and sends EMCY 0xFF01.
    bus.send(can.Message(arbitration_id=0x701, data=[0x05], is_extended_id=False))
    bus.send(can.Message(arbitration_id=0x000, data=[0x01, NODE], is_extended_id=False))
    time.sleep(0.05)
    t0 = time.time()
    bus.send(can.Message(arbitration_id=0x200 + NODE, data=[2, 0x2C, 0x01, 0, 0, 0, 0], is_extended_id=False))
    emcy_at = None
    for m in frames(bus, 1.0):
        if m.arbitration_id == 0x80 + NODE and m.data[0] == 0x01 and m.data[1] == 0xFF:
            emcy_at = m.timestamp - t0  # the kernel's receive time (epoch seconds)
            break
    assert emcy_at is not None, "no EMCY 0xFF01 after the command timeout"
    assert 0.25 < emcy_at < 0.6, f"EMCY 0xFF01 at {emcy_at:.3f} s after the last command"


def heartbeat_loss(bus, channel):
    # The master (node 1, watched every 500 ms by default) beats, then stops: EMCY 0x8130.
    for _ in range(10):
        bus.send(can.Message(arbitration_id=0x701, data=[0x05], is_extended_id=False))
        time.sleep(0.1)
    t0 = time.time()
    seen = None
    for m in frames(bus, 1.5):
        if m.arbitration_id == 0x80 + NODE and m.data[0] == 0x30 and m.data[1] == 0x81:
            seen = m.timestamp - t0  # the kernel's receive time (epoch seconds)
            break
    assert seen is not None, "no EMCY 0x8130 after the master's heartbeat stopped"
    assert seen < 1.0, f"EMCY 0x8130 only after {seen:.2f} s"
    # The master comes back: the error reset follows.
    bus.send(can.Message(arbitration_id=0x701, data=[0x05], is_extended_id=False))
    resets = [m for m in frames(bus, 0.5) if m.arbitration_id == 0x80 + NODE and list(m.data) == [0] * 8]
    assert resets, "no EMCY error reset when the master returned"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("check", choices=["malformed", "command-timeout", "heartbeat-loss"])
    ap.add_argument("--channel", default="vcan0")
    a = ap.parse_args()
    bus = can.Bus(interface="socketcan", channel=a.channel)
    try:
        {"malformed": malformed, "command-timeout": command_timeout, "heartbeat-loss": heartbeat_loss}[a.check](bus, a.channel)
    except AssertionError as e:
        print(f"{a.check}: {e}")
        return 1
    finally:
        bus.shutdown()
    print(f"{a.check}: ok")
    return 0


if __name__ == "__main__":
    sys.exit(main())
