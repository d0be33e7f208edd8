"""The table of docs/synthesis.md, from the commands it shows.

    python3 xtask/synthesis_table.py [--bin target/release/surrogate] [--cells 65,67,57,82]

Runs `surrogate synth --scenario intersection --cells C --reading R --gridding G [conventions]
--json` for both readings, both griddings and three sets of conventions (the sound defaults;
interior label faces only; the paper-like ones) and prints one Markdown row per run, read
from the printed JSON only.
"""

import argparse
import json
import subprocess
import sys
import time

CONVENTIONS = [
    ("sound (default)", []),
    ("interior faces", ["--labels", "interior"]),
    ("paper-like", ["--labels", "interior", "--label-reach", "epsilon", "--first-letter", "worst",
                    "--refinement", "per-step"]),
]


def fmt(v):
    return "—" if v is None else "%.4f" % v


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default="target/release/surrogate")
    ap.add_argument("--cells", default="65,67,57,82")
    args = ap.parse_args()
    print("| reading | gridding | conventions | x₀¹ containing | x₀¹ best-in-ε | x₀² containing | x₀² best-in-ε | max δ₁ | max δ₂ (lifted) | δ₃ | δ range | label reach (v_A, s_A, v_S, s_S) | first input (x₀¹, x₀²) | sweeps | guarantee | wall s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for reading in ["variance", "std-dev"]:
        for gridding in ["exact", "compatible"]:
            for name, flags in CONVENTIONS:
                cmd = [args.bin, "synth", "--scenario", "intersection", "--cells", args.cells,
                       "--reading", reading, "--gridding", gridding, "--json"] + flags
                t0 = time.perf_counter()
                p = subprocess.run(cmd, capture_output=True, text=True)
                wall = time.perf_counter() - t0
                if p.returncode != 0:
                    sys.exit("%s: %s" % (" ".join(cmd), p.stderr.strip()))
                v = json.loads(p.stdout)
                parts = v["delta_parts"]
                c = v["p_robust_by_initial"]["containing"]
                b = v["p_robust_by_initial"]["best-in-eps"]
                fi = ["none" if u is None else "%g" % u for u in v["first_input"]]
                print("| %s | %s | %s | %s | %s | %s | %s | %.4f | %.4f | %.4f | [%.4f, %.4f] | %s | [%s] | %d | %s | %.1f |" % (
                    reading, gridding, name, fmt(c[0]), fmt(b[0]), fmt(c[1]), fmt(b[1]),
                    max(parts["delta1_per_input"]), parts["delta2_max_lifted"], parts["delta3"],
                    v["delta_range"][0], v["delta_range"][1],
                    ", ".join("%.3f" % r for r in v["label_reach"]),
                    ", ".join(fi), v["sweeps"],
                    "yes" if v["guarantee"] else "NOT A GUARANTEE", wall))


if __name__ == "__main__":
    main()
