#!/usr/bin/env python3
"""A wrist rotator node served from its EDS by python-canopen (a peer nobody here wrote):
boot-up, heartbeat, SDO server on the EDS's dictionary, and TPDO1 (position, statusword)
every 50 ms, the position turning by 1,000 counts a tick.

Usage: wrist_node.py EDS --node 32 [--channel vcan0] [--seconds 30]
"""
import argparse
import struct
import time

import canopen

p = argparse.ArgumentParser()
p.add_argument("eds")
p.add_argument("--node", type=int, default=32)
p.add_argument("--channel", default="vcan0")
p.add_argument("--seconds", type=float, default=30)
a = p.parse_args()

net = canopen.Network()
net.connect(interface="socketcan", channel=a.channel)
node = canopen.LocalNode(a.node, a.eds)
net.add_node(node)
net.send_message(0x700 + a.node, [0x00])  # boot-up
node.nmt.start_heartbeat(100)
pos = 0
end = time.time() + a.seconds
while time.time() < end:
    pos -= 1000
    node.sdo["Position actual value"].raw = pos
    net.send_message(0x180 + a.node, struct.pack("<iH", pos, 0x0637))
    time.sleep(0.05)
node.nmt.stop_heartbeat()
net.disconnect()
