"""The CarPark1D tutorial (SySCoRe) in ten lines: synthesis, the bound, the controller, a run."""

import surrogate_synthesis as ss

model = ss.load("carpark1d")                                  # data/carpark1d.toml, shipped
result = model.synthesize(sweeps=60)                          # the tutorial's 60 sweeps
print("bound per initial state:", result.p_robust, "| guarantee:", result.guarantee)
print("value array:", result.lower.shape, "policy array:", result.policy.shape)
ctrl = result.controller()
print("input at x = 2.0 in the initial DFA state:", ctrl.input([2.0], result.dfa_initial))
mc = result.simulate(x0="2", runs=1000, trajectories=3)       # x0_near = 2.0, 1000 episodes
print("Monte Carlo: p_bounded %.4f in [%.4f, %.4f]" % (mc["p_bounded"], *mc["ci95_bounded"]))
print("first trajectory:", mc["trajectories"][0]["states"][:5, 0], mc["trajectories"][0]["outcome"])
