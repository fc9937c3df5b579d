#!/usr/bin/env python3
"""A third-party MainDevice (SOEM, through pysoem) against rig-sim's simulated EtherCAT segment.

Run by tests/tests/ethercat_pysoem.rs on one end of a veth pair whose other end rig-sim
serves. Prints one JSON object on stdout (the Rust test parses it into a typed struct);
whatever goes wrong is reported in it as "error" rather than as a traceback alone.

  --mode exchange  enumerate, map, reach OP, cycle at ~1 kHz at 0 V, then drive the EL4132
                   channel 1 and watch the EL5101 count move, then 0 V again
  --mode watchdog  reach OP, drive, stop sending for --pause-ms, resume at the same volts,
                   then 0 V: the simulated truth shows what the EL4132's SM watchdog did
"""

import argparse
import json
import struct
import sys
import time

import pysoem

EL5101, EL4132, EL3102 = 1, 2, 3
FULL_SCALE_CODE = 0x7FFF
FULL_SCALE_V = 10.0
PERIOD_S = 0.001
# A frame the machine delays (this VM stalls for tens of ms at random) is waited for, not
# counted as lost: the working counter is what the test judges.
RECEIVE_TIMEOUT_US = 200_000


def volts_code(v):
    return max(-FULL_SCALE_CODE, min(FULL_SCALE_CODE, round(v / FULL_SCALE_V * FULL_SCALE_CODE)))


class Cycler:
    def __init__(self, master):
        self.m = master
        self.wkcs = []
        self.counts = None  # EL5101 counter, unwrapped from 16 bits
        self._raw = None
        self.next = time.perf_counter()

    def set_volts(self, v):
        self.m.slaves[EL4132].output = struct.pack("<hh", volts_code(v), 0)

    def once(self):
        self.m.send_processdata()
        wkc = self.m.receive_processdata(RECEIVE_TIMEOUT_US)
        self.wkcs.append(wkc)
        raw = struct.unpack_from("<BHH", self.m.slaves[EL5101].input)[1]
        if self._raw is None:
            self.counts = raw
        else:
            step = (raw - self._raw + 0x8000) % 0x10000 - 0x8000
            self.counts += step
        self._raw = raw
        # Pace to the period; sleep most of it, spin the rest.
        self.next += PERIOD_S
        now = time.perf_counter()
        if self.next - now > 0.0003:
            time.sleep(self.next - now - 0.0003)
        while time.perf_counter() < self.next:
            pass
        if time.perf_counter() - self.next > 0.05:
            self.next = time.perf_counter()

    def run(self, seconds):
        for _ in range(int(round(seconds / PERIOD_S))):
            self.once()


def identify(master):
    return [
        {"name": s.name, "vendor": s.man, "product": s.id, "revision": s.rev}
        for s in master.slaves
    ]


def to_op(master, c):
    master.state_check(pysoem.SAFEOP_STATE, 50_000)
    master.state = pysoem.OP_STATE
    master.write_state()
    for _ in range(200):
        c.once()
        if master.state_check(pysoem.OP_STATE, 5_000) == pysoem.OP_STATE:
            return True
    return False


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--iface", required=True)
    ap.add_argument("--mode", choices=["exchange", "watchdog"], required=True)
    ap.add_argument("--seconds", type=float, default=1.5)
    ap.add_argument("--drive-volts", type=float, default=3.0)
    ap.add_argument("--pause-ms", type=float, default=300.0)
    a = ap.parse_args()
    out = {"mode": a.mode, "error": None}
    m = pysoem.Master()
    m.open(a.iface)
    try:
        n = m.config_init()
        out["found"] = n
        out["slaves"] = identify(m) if n > 0 else []
        if n != 4:
            raise RuntimeError(f"config_init found {n} SubDevices")
        out["io_bytes"] = m.config_map()
        out["expected_wkc"] = m.expected_wkc
        c = Cycler(m)
        c.set_volts(0.0)
        out["reached_op"] = to_op(m, c)
        if not out["reached_op"]:
            raise RuntimeError("the segment did not reach OP")
        m.read_state()
        out["states"] = [s.state for s in m.slaves]
        c.wkcs.clear()
        if a.mode == "exchange":
            t0 = time.perf_counter()
            c.run(a.seconds)
            out["cycle_seconds"] = time.perf_counter() - t0
            still = c.counts
            c.run(0.1)
            out["counts_moved_at_rest"] = c.counts - still
            c.set_volts(a.drive_volts)
            start = c.counts
            c.run(0.5)
            out["counts_moved_driven"] = c.counts - start
            c.set_volts(0.0)
            c.run(0.3)
        else:
            out["watchdog_ms"] = m.slaves[EL4132].get_watchdog("processdata")
            c.set_volts(a.drive_volts)
            c.run(0.4)
            out["pause_start_ns"] = time.monotonic_ns()
            time.sleep(a.pause_ms / 1000.0)
            out["pause_end_ns"] = time.monotonic_ns()
            c.next = time.perf_counter()
            c.run(0.3)
            out["resumed_until_ns"] = time.monotonic_ns()
            # The SM watchdog's status (0x0440, bit 0 set again: re-armed) and its expiry
            # counter (0x0442), read as any MainDevice would.
            wd = m.slaves[EL4132]._fprd(0x0440, 4)
            out["wd_status_0440"] = wd[0] | wd[1] << 8
            out["wd_counter_0442"] = wd[2]
            c.set_volts(0.0)
            c.run(0.2)
        out["cycles"] = len(c.wkcs)
        out["wkc_min"] = min(c.wkcs)
        out["wkc_max"] = max(c.wkcs)
        out["wkc_mismatches"] = sum(1 for w in c.wkcs if w != m.expected_wkc)
        m.state = pysoem.INIT_STATE
        m.write_state()
    except Exception as e:  # reported to the Rust test, which fails on it
        out["error"] = f"{type(e).__name__}: {e}"
    finally:
        m.close()
    json.dump(out, sys.stdout)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
