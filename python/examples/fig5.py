"""A Fig. 5-like plot of the intersection case study from Python.

The robust satisfaction probability (the synthesis' lower bound) over the initial positions
(s_A, s_S) of the agent and the simulator, at the velocities of each of the scenario's
initial states, on the quick grid of `surrogate reproduce` (62 × 52 × 62 × 100 cells; a
couple of GiB and minutes on two cores) or a smaller one given with `--cells`.

    python fig5.py                       # the quick grid, writes fig5_python_x0_<k>.png
    python fig5.py --cells 20,16,20,30   # a small grid, seconds
"""

import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import surrogate_synthesis as ss  # noqa: E402

QUICK = [62, 52, 62, 100]

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--cells", default=",".join(map(str, QUICK)), help="v_A,s_A,v_S,s_S")
parser.add_argument("--out", default="fig5_python", help="file name prefix")
opts = parser.parse_args()
cells = [int(c) for c in opts.cells.split(",")]

progress = ss.tqdm_progress(desc="value iteration")
result = ss.load("intersection").synthesize_intersection(cells=cells, progress=progress)
if progress is not None:
    progress.close()
summary = result.summary
print(result)

v_a, s_a, v_s, s_s = (np.asarray(result.centres(k)) for k in range(4))
for k, state in enumerate(summary["initial_states"], start=1):
    x0 = state["x0"]
    q = state["dfa_state"] if state["dfa_state"] is not None else result.dfa_initial
    i = int(np.abs(v_a - x0[0]).argmin())
    j = int(np.abs(v_s - x0[2]).argmin())
    plane = result.lower[q][i, :, j, :]             # shape (cells s_A, cells s_S), a view
    fig, ax = plt.subplots(figsize=(6, 4.5))
    mesh = ax.pcolormesh(s_s, s_a, plane, vmin=0.0, vmax=1.0, shading="nearest", cmap="viridis")
    ax.contour(s_s, s_a, plane, levels=[0.5, 0.9], colors="white", linewidths=0.8)
    ax.plot([x0[3]], [x0[1]], "r*", markersize=12, label=f"{state['name']}: p = {state['p_robust'] or float('nan'):.3f}")
    ax.set_xlabel("s_S (simulator position)")
    ax.set_ylabel("s_A (agent position)")
    ax.set_title(f"robust satisfaction probability, v_A = {v_a[i]:.2f}, v_S = {v_s[j]:.2f}")
    ax.legend(loc="lower right")
    fig.colorbar(mesh, ax=ax, label="lower bound")
    fig.tight_layout()
    name = f"{opts.out}_x0_{k}.png"
    fig.savefig(name, dpi=120)
    print("wrote", name)
