#!/usr/bin/env python3
"""The paper presets under every reading of the paper's ambiguous units (docs/model.md, Section 9).

Usage: python3 tools/paper_readings.py [RIG]     (RIG: the rig binary, default ./target/release/rig)

The paper gives its LQR weights (Q on y, R, the Kalman W and V) and its H2 weights (Wze, Wzf on
the outputs, We, Wf the sensor noises) without the units of y. This script takes the embedded
configuration (`rig config`), rewrites the [lqr] and [h2] sections for one reading at a time,
runs `rig experiment --config F --json` and prints the tip settling time of lqr-paper and
h2-paper at 0 / 30 / 60 / 100 g. A unit reading is applied to both designs at once: y1 = s_theta
* theta, y2 = s_tau * tau, so a weight on y scales by s^2 (LQR) or s (H2) and a noise variance
by 1/s^2 (or the standard deviation by 1/s). "W on degree states" also scales W's theta and
theta-dot entries; "W and V exchanged" makes the filter trust the model (W = I, V = the first
two printed entries).

Two readings change the designs but not the rig, so they run as design files (`rig design
--out`, then `rig experiment --design`) on the consistent truth plant: the torque constant
taken literally (4.1e-4 N.m/A, as torque and back-EMF constant, in the design model only),
and the LQR whose cost on y = Cx + Du drops the D u term (`[lqr] cost_feedthrough = false`).

Only the standard library is used. Nothing is written outside a temporary folder.
"""
import json
import os
import subprocess
import sys
import tempfile

RIG = sys.argv[1] if len(sys.argv) > 1 else "./target/release/rig"
DEG = 57.29577951308232
THETA = {"rad": 1.0, "deg": DEG}
TAU = {"N.m": 1.0, "kgf.m": 1 / 9.80665, "kgf.cm": 100 / 9.80665, "N.dm": 10.0,
       "N.mm": 1000.0, "lbf.in": 8.850746}
W_PAPER = [1e6, 3e6, 1.5e6, 2e6]


def replace_section(text, name, body):
    head, rest = text.split(f"[{name}]\n", 1)
    _, tail = rest.split("\n[", 1)
    return f"{head}[{name}]\n{body}\n\n[{tail}"


def config(base, s_theta, s_tau, w, v):
    lqr = (f"q_output = [{1e5 * s_theta**2!r}, {2e4 * s_tau**2!r}]\nr = 3.2\n"
           f"process_noise = [{', '.join(map(repr, w))}]\n"
           f"measurement_noise = [{v[0]!r}, {v[1]!r}]\ninput_disturbance = 0.0")
    h2 = (f"wm = 900.0\nwb = 800.0\nwe = {0.3 / s_theta!r}\nwf = {1.2 / s_tau!r}\n"
          f"wze = {3500 * s_theta!r}\nwzf = {1750 * s_tau!r}\nwu = 35.0\n"
          f"torque_feedthrough = false")
    # [lqr] and [h2] first, so that [tuned.lqr] and [tuned.h2] stay as they are.
    return replace_section(replace_section(base, "lqr", lqr), "h2", h2)


def settling(cfg_text, folder, tag):
    path = os.path.join(folder, f"{tag}.toml")
    with open(path, "w") as f:
        f.write(cfg_text)
    out = subprocess.run([RIG, "experiment", "--config", path, "--json"],
                         capture_output=True, text=True, check=True)
    rows = {}
    for s in json.loads(out.stdout)["settling"]:
        cell = s["settling_s"] if s["settled"] else float("inf")
        rows.setdefault(s["controller"], []).append(cell)
    return rows


def set_key(text, section, key, value):
    head, rest = text.split(f"[{section}]\n", 1)
    body, tail = rest.split("\n[", 1)
    lines = [f"{key} = {value}" if l.split(" = ")[0] == key else l for l in body.split("\n")]
    if not any(l.startswith(f"{key} = ") for l in lines):
        lines.insert(0, f"{key} = {value}")
    return f"{head}[{section}]\n" + "\n".join(lines) + f"\n[{tail}"


def design_readings(base, folder):
    """Settling of lqr-paper and h2-paper designed under a reading, run on the base truth."""
    lit = set_key(set_key(base, "motor", "torque_constant_nm_per_a", "0.00041"),
                  "motor", "back_emf_v_s_per_rad", "0.00041")
    nod = set_key(base, "lqr", "cost_feedthrough", "false")
    files = []
    for tag, text, presets in [("literal-ki", lit, ["lqr-paper", "h2-paper"]),
                               ("no-d-cost", nod, ["lqr-paper"])]:
        cfg = os.path.join(folder, f"{tag}.toml")
        with open(cfg, "w") as f:
            f.write(text)
        for p in presets:
            out = os.path.join(folder, f"{tag}-{p}.bin")
            subprocess.run([RIG, "design", "--config", cfg, "--out", out, "--preset", p],
                           capture_output=True, text=True, check=True)
            files.append(out)
    cmd = [RIG, "experiment", "--json"] + [a for f in files for a in ("--design", f)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True)
    rows = {}
    for s in json.loads(out.stdout)["settling"]:
        cell = s["settling_s"] if s["settled"] else float("inf")
        rows.setdefault(s["controller"], []).append(cell)
    return rows


def main():
    base = subprocess.run([RIG, "config"], capture_output=True, text=True, check=True).stdout
    readings = []
    for tn, st in THETA.items():
        for qn, sq in TAU.items():
            v = [1 / st**2, 1 / sq**2]
            readings.append((f"y in {tn}, {qn}", st, sq, W_PAPER, v))
            if tn == "deg":
                w = [W_PAPER[0] / st**2, W_PAPER[1], W_PAPER[2] / st**2, W_PAPER[3]]
                readings.append((f"y in {tn}, {qn}; W on degree states", st, sq, w, v))
    readings.append(("W and V exchanged (W = I, V = diag(1e6, 3e6))", 1.0, 1.0,
                     [1.0] * 4, [1e6, 3e6]))
    fmt = lambda xs: " ".join(f"{x:5.2f}" if x != float("inf") else "  >6 " for x in xs)
    print(f"{'reading':<44} {'lqr-paper 0/30/60/100 g':<25} {'h2-paper 0/30/60/100 g':<25}")
    with tempfile.TemporaryDirectory() as folder:
        for i, (name, st, sq, w, v) in enumerate(readings):
            r = settling(config(base, st, sq, w, v), folder, f"r{i}")
            print(f"{name:<44} {fmt(r['lqr-paper']):<25} {fmt(r['h2-paper']):<25}")
        d = design_readings(base, folder)
        print(f"{'Ki = 4.1e-4 N.m/A literally (designs only)':<44} "
              f"{fmt(d['literal-ki-lqr-paper']):<25} {fmt(d['literal-ki-h2-paper']):<25}")
        print(f"{'LQR cost without the D u term':<44} {fmt(d['no-d-cost-lqr-paper']):<25}")
        r = settling(base, folder, "pd")
        print(f"{'PD alone':<44} {fmt(r['pd']):<25}")


if __name__ == "__main__":
    main()
