#!/usr/bin/env python3
"""python-canopen (a CANopen master nobody here wrote) against the myohand node.

Usage: interop_node.py EDS --interface socketcand --host H --port P [--channel vcan0]
       interop_node.py EDS --interface socketcan --channel vcan0
       interop_node.py EDS --interface slcan --channel /dev/pts/N (an SLCAN adapter, or a pty)
Prints one line per scenario and "N passed, N failed"; exit 1 on any failure.
"""
import argparse
import sys
import time
import traceback

import canopen
from canopen.sdo.exceptions import SdoAbortedError

NODE = 16
KEY = 0x4D594F48
results = []


def scenario(fn):
    try:
        fn()
        results.append((fn.__name__, None))
        print(f"ok   {fn.__name__}", flush=True)
    except Exception as e:  # noqa: BLE001 - report every failure, go on
        results.append((fn.__name__, e))
        print(f"FAIL {fn.__name__}: {e!r}", flush=True)
        traceback.print_exc()


def expect_abort(code, f):
    try:
        f()
    except SdoAbortedError as e:
        assert e.code == code, f"abort 0x{e.code:08X}, expected 0x{code:08X}"
        return
    raise AssertionError(f"no abort, expected 0x{code:08X}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("eds")
    ap.add_argument("--interface", default="socketcand")
    ap.add_argument("--channel", default="vcan0")
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=29536)
    ap.add_argument("--only", default="", help="comma-separated checks to run (all by default)")
    a = ap.parse_args()

    net = canopen.Network()
    kw = dict(interface=a.interface, channel=a.channel)
    if a.interface == "socketcand":
        kw.update(host=a.host, port=a.port)
    if a.interface == "slcan":
        kw.update(bitrate=1000000, sleep_after_open=0)
    net.connect(**kw)
    node = net.add_node(NODE, a.eds)
    node.sdo.RESPONSE_TIMEOUT = 2.0

    def sdo_expedited_read_and_write():
        assert node.sdo[0x1018][1].raw == 0x4D594F00
        node.sdo[0x1017].raw = 100
        assert node.sdo[0x1017].raw == 100
        assert node.sdo["Grip tuning"]["Command timeout"].raw == 300

    def nmt_and_heartbeat():
        node.nmt.wait_for_heartbeat(2)
        assert node.nmt.state == "PRE-OPERATIONAL", node.nmt.state
        node.nmt.state = "OPERATIONAL"
        time.sleep(0.3)
        node.nmt.wait_for_heartbeat(2)
        assert node.nmt.state == "OPERATIONAL", node.nmt.state
        node.nmt.state = "PRE-OPERATIONAL"
        time.sleep(0.3)
        node.nmt.wait_for_heartbeat(2)
        assert node.nmt.state == "PRE-OPERATIONAL", node.nmt.state

    def sdo_segmented_upload_and_download():
        assert node.sdo[0x1008].raw == "myohand"
        node.sdo[0x2F00][1].raw = KEY
        node.sdo[0x2F01].raw = "fitting 2026-12, left hand"
        assert node.sdo[0x2F01].raw == "fitting 2026-12, left hand"

    def sdo_block_download_and_upload():
        node.sdo[0x2F00][1].raw = KEY
        with node.sdo.open(0x2F01, 0, "wb", size=24, block_transfer=True) as f:
            f.write(b"written by block transfer"[:24])
        with node.sdo.open(0x2F01, 0, "rb", block_transfer=True) as f:
            assert f.read() == b"written by block transfer"[:24]

    def sdo_abort_codes():
        expect_abort(0x06020000, lambda: node.sdo.upload(0x5555, 0))
        expect_abort(0x06090011, lambda: node.sdo.upload(0x2100, 0x40))
        expect_abort(0x06010002, lambda: node.sdo.download(0x2001, 1, b"\x01"))
        expect_abort(0x06070013, lambda: node.sdo.download(0x1017, 0, b"\x01"))
        node.sdo[0x2F00][1].raw = KEY
        expect_abort(0x06090031, lambda: node.sdo.download(0x2100, 1, (60000).to_bytes(2, "little")))
        assert node.sdo[0x2100][1].raw == 400, "nothing changed"

    def locked_entry_without_key():
        node.nmt.state = "RESET"  # locks again
        time.sleep(0.5)
        expect_abort(0x08000020, lambda: node.sdo.download(0x2100, 1, (450).to_bytes(2, "little")))

    def pdo_configuration_of_the_remote_node():
        node.sdo[0x1017].raw = 100
        node.tpdo.read()
        t3 = node.tpdo[3]
        t3.clear()
        t3.add_variable(0x2001, 6)
        t3.add_variable(0x2001, 8)
        t3.trans_type = 254
        t3.event_timer = 50
        t3.enabled = True
        node.tpdo.save()
        node.tpdo.read()
        assert node.tpdo[3].enabled and len(node.tpdo[3].map) == 2, node.tpdo[3].map
        node.nmt.state = "OPERATIONAL"
        t = node.tpdo[3].wait_for_reception(2)
        assert t is not None, "TPDO3 received"
        node.nmt.state = "PRE-OPERATIONAL"

    def emcy_on_master_heartbeat_loss():
        node.sdo[0x2F00][1].raw = KEY  # the master's watch is a guard: it needs the key
        node.sdo[0x1016][1].raw = (1 << 16) | 200  # watch node 1 (us) every 200 ms
        for _ in range(5):
            net.send_message(0x701, [0x05])
            time.sleep(0.05)
        node.emcy.reset()
        err = node.emcy.wait(0x8130, 2)  # we stop sending
        assert err is not None and err.code == 0x8130, err
        node.emcy.reset()
        net.send_message(0x701, [0x05])  # the master is back
        reset = node.emcy.wait(0x0000, 1)
        assert reset is not None, "EMCY error reset when the heartbeat returns"
        net.send_message(0x701, [0x05])
        assert node.sdo[0x1001].raw == 0, "error register cleared"
        # The watch is not turned off while the master is watched; once it is gone, it may be.
        expect_abort(0x08000022, lambda: setattr(node.sdo[0x1016][1], "raw", 0))
        # Once the master is lost (two of its 200 ms periods, on the node's clock: a target
        # in lock-step with the plant may run slower than the wall's), the watch may go; until
        # then the only refusal is the guard's.
        deadline = time.monotonic() + 10
        while True:
            time.sleep(0.2)
            try:
                node.sdo[0x1016][1].raw = 0
                break
            except SdoAbortedError as e:
                assert e.code == 0x08000022 and time.monotonic() < deadline, e

    def store_with_the_standard_signature():
        node.sdo[0x1017].raw = 250
        node.nmt.state = "RESET"  # locks again; 0x1017 back to its stored value
        time.sleep(0.5)
        node.sdo[0x1017].raw = 250
        expect_abort(0x08000020, node.store)  # "save" needs the access key
        expect_abort(0x08000020, node.restore)  # and so does "load"
        node.sdo[0x2F00][1].raw = KEY
        node.store()  # python-canopen writes "save"
        node.nmt.state = "RESET"
        time.sleep(0.5)
        assert node.sdo[0x1017].raw == 250
        node.sdo[0x2F00][1].raw = KEY  # the reset locked it again
        node.restore()
        node.nmt.state = "RESET"
        time.sleep(0.5)
        assert node.sdo[0x1017].raw == 1000

    for s in [sdo_expedited_read_and_write, nmt_and_heartbeat, sdo_segmented_upload_and_download,
              sdo_block_download_and_upload, sdo_abort_codes, locked_entry_without_key,
              pdo_configuration_of_the_remote_node, emcy_on_master_heartbeat_loss,
              store_with_the_standard_signature]:
        if not a.only or s.__name__ in a.only.split(","):
            scenario(s)
    net.disconnect()
    failed = sum(1 for _, e in results if e)
    print(f"python-canopen {canopen.__version__}: {len(results) - failed} passed, {failed} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
