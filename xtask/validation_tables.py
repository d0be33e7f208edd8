"""The tables of docs/validation.md, from the commands they show.

Runs every tutorial through `surrogate synth … --json --save DIR --force` (both gridding
modes, the sound defaults and the paper-like conventions) and then
`surrogate simulate --controller policy:DIR --x0 all --runs 1000 --json`, and prints the two
Markdown tables. It only reads the JSON the commands print; nothing is typed in.

    python3 xtask/validation_tables.py [--bin target/release/surrogate] [--out DIR]
"""

import argparse
import json
import subprocess
import sys
import time

RUNS = [
    ("carpark1d", "exact", []),
    ("carpark1d", "compatible", []),
    ("carpark2d", "compatible", ["--sweeps", "60"]),
    ("carpark2d", "exact", ["--sweeps", "60"]),
    ("carpark2d", "compatible", []),
    ("carpark2d", "exact", []),
    ("carpark2d-36", "compatible", ["--sweeps", "60"]),
    ("carpark2d-36", "exact", ["--sweeps", "60"]),
    ("carpark2d-36", "compatible", []),
    ("carpark2d-36", "exact", []),
    ("package-delivery", "compatible", []),
    ("package-delivery", "compatible", ["--ignore-quirks"]),
    ("package-delivery", "exact", []),
]

# The paper-like refinement of the same controllers (NOT a guarantee), simulated beside.
PER_STEP = ["--refinement", "per-step"]


def run(cmd):
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        sys.exit("%s failed (%d): %s" % (" ".join(cmd), p.returncode, p.stderr.strip()))
    return json.loads(p.stdout), wall


def fmt_p(v):
    return "—" if v is None else "%.4f" % v


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default="target/release/surrogate")
    ap.add_argument("--out", default="target/validation")
    args = ap.parse_args()
    synth_rows = []
    mc_rows = []
    for name, gridding, extra in RUNS:
        tag = "%s-%s%s" % (name, gridding, "".join(e.replace("--", "-") for e in extra))
        folder = "%s/%s" % (args.out, tag)
        shown = ["surrogate", "synth", "--scenario", name, "--gridding", gridding] + extra
        v, wall = run([args.bin] + shown[1:] + ["--json", "--save", folder, "--force"])
        label = gridding
        if name == "package-delivery" and gridding == "compatible":
            label += "" if "--ignore-quirks" in extra else " + quirk"
        best = v["p_robust_by_initial"]["best-in-eps"]
        cont = v["p_robust_by_initial"]["containing"]
        rel = v["relation"] or {}
        synth_rows.append(
            "| %s | %s | `%s` | %.6g | %s | %d (%s, %.1e) | %s | %s | %s | %.2f + %.2f + %.2f | %.2f |"
            % (
                name,
                label,
                " ".join(shown),
                v["delta"],
                rel.get("route", "—"),
                v["sweeps"],
                v["stop_reason"],
                v["residual"],
                " / ".join(fmt_p(p) for p in best),
                " / ".join(fmt_p(p) for p in cont),
                "yes" if v["guarantee"] else "NO: " + "; ".join(v["not_a_guarantee"]),
                v["build_s"],
                v["relation_s"],
                v["synth_s"],
                wall,
            )
        )
        for refinement, flags in [("coupled", []), ("per-step", PER_STEP)]:
            m, wall = run(
                [args.bin, "simulate", "--controller", "policy:" + folder, "--x0", "all",
                 "--runs", "1000", "--json"] + flags
            )
            for r in m["results"]:
                lo, hi = r["ci95_bounded"]
                guarantee = r.get("guarantee") and refinement == "coupled"
                ok = r["p_robust"] is None or hi >= r["p_robust"]
                mc_rows.append(
                    "| %s | %s | %s | %s %s | %d | %d | %d | %.4f | %.4f [%.4f, %.4f] | %s | %s | %.2f |"
                    % (
                        name,
                        label,
                        refinement,
                        r["x0_name"],
                        r["x0"],
                        r["runs"],
                        r["success"],
                        r["failure"],
                        r["p_empirical"] if r["p_empirical"] is not None else float("nan"),
                        r["p_bounded"],
                        lo,
                        hi,
                        fmt_p(r["p_robust"]),
                        ("yes" if ok else "VIOLATED") if guarantee else ("NOT A GUARANTEE" + ("" if ok else ", violated")),
                        wall,
                    )
                )
    print("| scenario | gridding | command (`--json` added) | δ | route | sweeps (stop) | p_robust best-in-ε | p containing | guarantee | build + relation + synthesis s | wall s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    print("\n".join(synth_rows))
    print()
    print("| scenario | gridding | refinement | initial state | runs | success | failure | p_empirical | p_bounded [95 % Wilson] | p_robust | bound ≤ p_bounded (upper end) | wall s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    print("\n".join(mc_rows))


if __name__ == "__main__":
    main()
