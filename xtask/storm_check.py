"""Cross-check of `surrogate synth` against Storm (run by `cargo xtask storm-check`).

Reads one exported DRN model (cells, an absorbing `outside` state, propositions as labels,
`init` on the scenario's first initial cell) and the folder written by
`surrogate synth --save DIR` (header.json plus little-endian f64 arrays), asks Storm for
Pmax of the scenario's reach-avoid formula with sound value iteration at a tight precision,
and compares it with our value from the DFA's initial state (`p_initial.f64`, one value per
cell: the probability when the cell is the first state, its label read first).

Prints one JSON object on stdout.
"""

import argparse
import json
import re
import struct
import sys
import time


def pctl_of(formula):
    """'(safe & !collision) U target' -> '("safe" & !"collision") U "target"'."""
    def quote(m):
        word = m.group(0)
        if word in ("U", "X", "F", "true"):
            return word
        return '"%s"' % word
    return re.sub(r"[A-Za-z_][A-Za-z0-9_.]*", quote, formula)


def read_f64(path):
    with open(path, "rb") as f:
        data = f.read()
    n = len(data) // 8
    return struct.unpack("<%dd" % n, data)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--drn", required=True)
    ap.add_argument("--ours", required=True, help="folder written by surrogate synth --save")
    ap.add_argument("--precision", default="1/10000000000")
    args = ap.parse_args()

    import stormpy
    from stormpy.environments import MinMaxMethod

    with open(args.ours + "/header.json") as f:
        header = json.load(f)
    ours = read_f64(args.ours + "/p_initial.f64")
    n_cells = header["n_cells"]
    if len(ours) != n_cells:
        sys.exit("p_initial.f64 has %d values, header says %d cells" % (len(ours), n_cells))

    t0 = time.perf_counter()
    model = stormpy.build_model_from_drn(args.drn)
    t_build = time.perf_counter() - t0

    env = stormpy.Environment()
    solver = env.solver()
    solver.force_soundness = True
    mm = solver.min_max()
    mm.method = MinMaxMethod.SOUND_VALUE_ITERATION
    mm.precision = stormpy.Rational(args.precision)
    mm.relative_termination_criterion = False

    prop_text = "Pmax=? [ %s ]" % pctl_of(header["formula"])
    props = stormpy.parse_properties(prop_text)
    t0 = time.perf_counter()
    result = stormpy.model_checking(model, props[0], environment=env)
    t_check = time.perf_counter() - t0

    if model.nr_states != n_cells + 1:
        sys.exit("the DRN model has %d states, expected %d cells + outside" % (model.nr_states, n_cells))
    values = result.get_value_vector() if hasattr(result, "get_value_vector") else None
    max_diff = 0.0
    worst = None
    for s in range(n_cells):
        v = values[s] if values is not None else result.get_value(s)
        d = abs(v - ours[s])
        if d > max_diff:
            max_diff = d
            worst = s
    outside = values[n_cells] if values is not None else result.get_value(n_cells)
    init = list(model.labeling.get_states("init"))
    init_state = init[0] if init else None
    out = {
        "property": prop_text,
        "states": model.nr_states,
        "transitions": model.nr_transitions,
        "choices": model.nr_choices,
        "storm_build_s": t_build,
        "storm_check_s": t_check,
        "max_abs_diff": max_diff,
        "worst_cell": worst,
        "outside_value": outside,
        "init_state": init_state,
        "storm_init": (values[init_state] if values is not None else result.get_value(init_state)) if init_state is not None else None,
        "ours_init": ours[init_state] if init_state is not None and init_state < n_cells else None,
        "precision": args.precision,
        "method": "sound value iteration",
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
