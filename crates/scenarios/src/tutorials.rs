//! Issue 6: the reference toolbox's tutorials end to end, checked for structure (no typed-in
//! numbers). Grids are shrunk through [`Overrides::cells`] and sweeps bounded through
//! [`Overrides::sweeps`], so the tests stay fast; docs/validation.md has the full-size runs.
//!
//! Per scenario and gridding mode: δ of the gridding relation in (0, 1) (compatible; the
//! exact mode's may be 0 when the grid error ±h/2 is absorbed by the contraction) and never
//! larger in the exact mode than in the compatible one on the same grid; every value at an
//! initial state in [0, 1] with best-in-ε ≥ containing; the policy defined on every
//! reachable product state and attaining the value it is credited with; a handful of closed-
//! loop runs of the continuous model whose outcomes add up.

use std::collections::BTreeSet;
use std::sync::Arc;

use abstraction::memory::MemoryLimit;
use abstraction::sparse::build_sparse_from_fn;
use gmdp_core::{DfaStateId, InputId, Labelling, McConfig, Par, StateId};
use synth::{CellChoice, NoObserver, StateKind};

use pipeline::linear::{self, Overrides, Run, Settings};
use pipeline::{DeltaSource, Gridding as GriddingMode, ModelFile};

fn load(name: &str) -> ModelFile {
    let text = match name {
        "carpark1d" => include_str!("../data/carpark1d.toml"),
        "carpark2d" => include_str!("../data/carpark2d.toml"),
        "carpark2d-36" => include_str!("../data/carpark2d-36.toml"),
        "package-delivery" => include_str!("../data/package-delivery.toml"),
        "my-robot" => include_str!("../data/my-robot.toml"),
        other => panic!("no scenario {other}"),
    };
    ModelFile::parse(text, name).unwrap()
}

fn settings(
    file: &ModelFile,
    mode: GriddingMode,
    cells: Option<Vec<usize>>,
    sweeps: Option<usize>,
) -> Settings {
    let o = Overrides { cells, gridding: Some(mode), sweeps, ..Overrides::default() };
    Settings::resolve(file, &o).unwrap()
}

/// `settings` with δ = 0 (for checks of the policy that do not need the relation, on grids
/// too coarse for it).
fn without_delta(mut s: Settings) -> Settings {
    s.delta = DeltaSource::None;
    s
}

fn run(file: &ModelFile, s: Settings) -> Run {
    linear::run(file, s, MemoryLimit::gib(2.0), &mut NoObserver, None).unwrap()
}

/// The value-consistency of the policy: where `V_q(x̂) > 0`, the policy's input `u` has
/// `E[W_q | x̂, u] − δ ≥ V_q(x̂)` (the value is backed by the input the controller applies),
/// checked with the operator's independent brute-force expectation on every `stride`-th cell.
fn check_policy_attains_values(r: &Run, stride: usize) {
    let dfa = &r.dfa;
    let labels = &r.abstraction.labels;
    let n = r.abstraction.grid.n_cells();
    let sets = labels.letter_sets();
    for q in 0..dfa.n_states() {
        let q = DfaStateId::new(q);
        let Some(values) = r.synthesis.lower.array(q) else { continue };
        let w: Vec<f64> = (0..n)
            .map(|c| {
                let cell = StateId::new(c);
                r.synthesis.lower.before_reading(
                    dfa,
                    q,
                    &sets[labels.letter_set_of(cell) as usize],
                    cell,
                )
            })
            .collect();
        for c in (0..n).step_by(stride) {
            let cell = StateId::new(c);
            let u =
                r.synthesis.policy.input(q, cell).expect("an active DFA state has a policy table");
            assert!(u.index() < r.abstraction.inputs.len());
            if values[c] > 0.0 {
                let e = r
                    .abstraction
                    .operator
                    .as_f64()
                    .expect("model files run in f64")
                    .expectation(&w, 0.0, cell, u);
                assert!(
                    e - r.delta.delta >= values[c] - 1e-9,
                    "q{} cell {c}: input {} gives {} − δ {} < V {}",
                    q.index(),
                    u.index(),
                    e,
                    r.delta.delta,
                    values[c]
                );
            }
        }
    }
}

/// Every product state reachable from the initial states under the policy, on the explicit
/// abstraction (the sparse oracle of the same kernels), has a policy input.
fn check_policy_on_reachable(file: &ModelFile, r: &Run) {
    let grid = &r.abstraction.grid;
    let a = file.model.nominal_a();
    let b = file.model.b.clone();
    let points = r.abstraction.inputs.points().to_vec();
    let n = grid.dim();
    let mdp = build_sparse_from_fn(
        grid,
        points.len(),
        &r.abstraction.grid_std_devs,
        r.settings.kernel(),
        0.0,
        MemoryLimit::gib(1.0),
        |multi, input, out| {
            for i in 0..n {
                let mut v = file.model.offset[i];
                for j in 0..n {
                    v += a[(i, j)] * grid.axis_centre(j, multi[j]);
                }
                for (k, uk) in points[input].iter().enumerate() {
                    v += b[(i, k)] * uk;
                }
                out[i] = v;
            }
        },
    )
    .unwrap();
    let dfa = &r.dfa;
    let labels = &r.abstraction.labels;
    let sets = labels.letter_sets();
    let mut seen: BTreeSet<(usize, usize)> = BTreeSet::new();
    let mut stack = Vec::new();
    for init in &r.initial {
        // The cell of x₀ (on grids this coarse it need not be related under ε: the check is
        // about the policy on every product state reachable from it).
        let Some(cell) = gmdp_core::CellLocator::containing_cell(&r.abstraction.grid, &init.x0)
        else {
            continue;
        };
        for &a in &sets[labels.letter_set_of(cell) as usize] {
            let q = dfa.next(dfa.initial(), a);
            if dfa.kind(q) == StateKind::Active && seen.insert((q.index(), cell.index())) {
                stack.push((q, cell));
            }
        }
    }
    assert!(!stack.is_empty(), "no initial product state is active");
    while let Some((q, cell)) = stack.pop() {
        let u = r.synthesis.policy.input(q, cell).unwrap_or_else(|| {
            panic!("no policy at reachable (q{}, cell {})", q.index(), cell.index())
        });
        assert!(u.index() < points.len());
        let (cols, probs) = mdp.row(cell, InputId::new(u.index()));
        for (&c, &p) in cols.iter().zip(probs) {
            if p <= 0.0 {
                continue;
            }
            let next = StateId::new(c as usize);
            for &a in &sets[labels.letter_set_of(next) as usize] {
                let q2 = dfa.next(q, a);
                if dfa.kind(q2) == StateKind::Active && seen.insert((q2.index(), next.index())) {
                    stack.push((q2, next));
                }
            }
        }
    }
    assert!(seen.len() > 1, "the reachable set is trivial");
}

/// A handful of closed-loop runs of the continuous model under the refined controller.
fn check_monte_carlo(file: &ModelFile, r: &Run, runs: u64) -> gmdp_core::McSummary {
    let controller = linear::refined_controller(
        file,
        Arc::new(r.abstraction.grid.clone()),
        Arc::new(r.dfa.clone()),
        Arc::new(r.synthesis.lower.clone()),
        Arc::new(r.synthesis.policy.clone()),
        r.abstraction.inputs.points().to_vec(),
        r.ball.clone(),
        r.settings.initial_cell,
        r.delta
            .relation
            .as_ref()
            .map(|rel| linear::coupling_rule(file, &r.settings, &r.abstraction.grid, rel).unwrap()),
    );
    let config = McConfig {
        runs,
        seed: 7,
        horizon: file.simulation.horizon,
        par: Par::Rayon,
        params: linear::params_choice(file, false),
    };
    let (_, x0) = &file.initial_states[0];
    let s = linear::monte_carlo(file, &controller, Arc::new(r.dfa.clone()), x0, &config).unwrap();
    assert_eq!(s.success + s.failure + s.discarded, runs);
    assert_eq!(s.discarded, 0, "leaving X is a failure, never a discard");
    assert!(s.p_empirical.is_some_and(|p| (0.0..=1.0).contains(&p)));
    s
}

fn check_values(r: &Run) {
    for init in &r.initial {
        for v in [init.containing, init.best_in_eps].into_iter().flatten() {
            assert!((0.0..=1.0).contains(&v.value), "{}: {}", init.name, v.value);
        }
        let c = init.containing.expect("x₀ lies in the grid");
        if let Some(b) = init.best_in_eps {
            assert!(
                b.value >= c.value,
                "{}: best-in-ε {} < containing {}",
                init.name,
                b.value,
                c.value
            );
        }
    }
}

/// Both modes on the same grid: δ_compatible ∈ (0, 1), δ_exact ∈ [0, δ_compatible].
fn check_delta_order(file: &ModelFile, cells: &[usize]) -> (f64, f64) {
    let mut deltas = Vec::new();
    for mode in [GriddingMode::Exact, GriddingMode::Compatible] {
        let s = settings(file, mode, Some(cells.to_vec()), None);
        let grid = linear::grid(file, &s).unwrap();
        let rel = linear::relation(file, &s, &grid).unwrap();
        assert!(rel.verification.verified);
        deltas.push(rel.delta);
    }
    let (exact, compatible) = (deltas[0], deltas[1]);
    assert!(compatible > 0.0 && compatible < 1.0, "compatible δ {compatible}");
    assert!((0.0..1.0).contains(&exact), "exact δ {exact}");
    assert!(exact <= compatible, "exact δ {exact} > compatible δ {compatible}");
    (exact, compatible)
}

#[test]
fn carpark1d_end_to_end() {
    let file = load("carpark1d");
    check_delta_order(&file, &file.abstraction.cells.clone());
    for mode in [GriddingMode::Exact, GriddingMode::Compatible] {
        let r = run(&file, settings(&file, mode, None, None));
        assert!(r.delta.delta > 0.0 && r.delta.delta < 1.0, "{mode:?}: δ {}", r.delta.delta);
        assert_eq!(r.synthesis.stop.as_str(), "converged");
        check_values(&r);
        check_policy_attains_values(&r, 1);
        check_policy_on_reachable(&file, &r);
        let s = check_monte_carlo(&file, &r, 200);
        // Soundness, statistically: the 95 % interval of the empirical probability reaches
        // the lower bound (computed δ, no quirk: the guarantee applies).
        let p = r.initial[0].under(r.settings.initial_cell).unwrap().value;
        assert!(s.ci95.unwrap().1 >= p, "{mode:?}: empirical {:?} below the bound {p}", s.ci95);
    }
}

#[test]
fn carpark2d_end_to_end_and_the_fixed_sweep_count() {
    let file = load("carpark2d");
    let cells = vec![40, 40];
    check_delta_order(&file, &cells);
    for mode in [GriddingMode::Exact, GriddingMode::Compatible] {
        let r = run(&file, settings(&file, mode, Some(cells.clone()), None));
        assert!(r.delta.delta > 0.0 && r.delta.delta < 1.0);
        check_values(&r);
        check_policy_attains_values(&r, 3);
        check_policy_on_reachable(&file, &r);
        check_monte_carlo(&file, &r, 20);
    }
    // The tutorial's fixed sweep count: exactly that many sweeps, reported as such, and
    // a lower bound that grows with more sweeps.
    let r60 = run(&file, settings(&file, GriddingMode::Compatible, Some(cells.clone()), Some(60)));
    assert_eq!(r60.synthesis.sweeps, 60);
    assert_eq!(r60.synthesis.stop.as_str(), "sweep-count");
    let r5 = run(&file, settings(&file, GriddingMode::Compatible, Some(cells), Some(5)));
    let q = r5.dfa.initial();
    let cell = r5.initial[0].containing.unwrap().cell.unwrap();
    assert!(r5.synthesis.lower.get(q, cell) <= r60.synthesis.lower.get(q, cell));
}

#[test]
fn carpark2d_36_inputs_end_to_end() {
    let file = load("carpark2d-36");
    assert_eq!(file.input_points().len(), 36);
    // ε = 0.15 needs ‖±h‖ < ε in the compatible mode: at least 189 cells per axis.
    check_delta_order(&file, &file.abstraction.cells.clone());
    for (mode, sweeps) in [(GriddingMode::Exact, 4), (GriddingMode::Compatible, 25)] {
        let r = run(&file, settings(&file, mode, None, Some(sweeps)));
        assert!(r.delta.delta > 0.0 && r.delta.delta < 1.0);
        check_values(&r);
        assert!(r.initial[0].best_in_eps.is_some(), "{mode:?}: no cell within ε of x₀");
        check_policy_attains_values(&r, 149);
        check_monte_carlo(&file, &r, 10);
    }
    let small = run(
        &file,
        without_delta(settings(&file, GriddingMode::Compatible, Some(vec![40, 40]), None)),
    );
    check_policy_on_reachable(&file, &small);
}

#[test]
fn package_delivery_end_to_end() {
    let file = load("package-delivery");
    // The compatible relation needs ‖±h‖ ≤ ε = 0.075: at least 227 cells per axis.
    let cells = vec![240, 240];
    check_delta_order(&file, &cells);
    // Compatible with the recorded run's quirk: reported, and no guarantee.
    let quirk = settings(&file, GriddingMode::Compatible, Some(cells.clone()), Some(15));
    assert!(quirk.quirk_grid_std_devs.is_some() && !quirk.guarantee());
    assert!(quirk.notes.iter().any(|n| n.starts_with("QUIRK")));
    let r = run(&file, quirk);
    assert_eq!(r.abstraction.grid_std_devs, vec![0.2, 0.2]);
    check_values(&r);
    check_policy_attains_values(&r, 97);
    check_monte_carlo(&file, &r, 10);
    // Both active DFA states (empty-handed, carrying) have values and policies.
    for q in 0..2 {
        assert!(r.synthesis.lower.array(DfaStateId::new(q)).is_some());
        assert!(r.synthesis.policy.table(DfaStateId::new(q)).is_some());
    }
    // The exact mode drops the quirk (it is compatible-only) and is sound.
    let exact = settings(&file, GriddingMode::Exact, Some(vec![120, 120]), Some(4));
    assert!(exact.quirk_grid_std_devs.is_none() && exact.guarantee());
    let r = run(&file, exact);
    assert_eq!(r.abstraction.grid_std_devs, vec![1.0, 1.0]);
    check_values(&r);
    check_policy_attains_values(&r, 61);
    // Sound compatible mode: --ignore-quirks.
    let o = Overrides {
        cells: Some(cells),
        ignore_quirks: true,
        sweeps: Some(3),
        ..Overrides::default()
    };
    let s = Settings::resolve(&file, &o).unwrap();
    assert!(s.guarantee());
    let r = run(&file, s);
    assert_eq!(r.abstraction.grid_std_devs, vec![1.0, 1.0]);
    check_values(&r);
}

#[test]
fn the_readme_walk_through_model_runs() {
    let file = load("my-robot");
    let r = run(&file, settings(&file, file.abstraction.gridding, None, None));
    assert!(r.settings.guarantee());
    assert!(r.delta.delta > 0.0 && r.delta.delta < 1.0);
    check_values(&r);
    check_policy_attains_values(&r, 97);
    check_monte_carlo(&file, &r, 20);
    assert!(r.initial.iter().all(|i| i.best_in_eps.is_some()));
}

#[test]
fn coupled_dynamics_take_the_sparse_route_and_agree_with_the_tensor_route() {
    // carpark1d's dynamics embedded in a 2-D model whose second axis drives the first
    // (a coupling to a higher axis: no per-axis structure for the tensor operators).
    let text = include_str!("../data/carpark2d.toml")
        .replace("A = [[0.9, 0.0], [0.0, 0.9]]", "A = [[0.9, 0.05], [0.0, 0.9]]");
    let coupled = ModelFile::parse(&text, "coupled").unwrap();
    let s = settings(&coupled, GriddingMode::Compatible, Some(vec![24, 24]), Some(20));
    let r = run(&coupled, without_delta(s));
    assert_eq!(r.abstraction.route, "sparse");
    check_values(&r);
    check_policy_attains_values(&r, 1);
    // Without the coupling both routes exist; their values agree to rounding when the sparse
    // rows keep every entry, and the truncated rows (lost mass) only lower the bound.
    let plain = load("carpark2d");
    let mut s = without_delta(settings(&plain, GriddingMode::Exact, Some(vec![16, 16]), Some(20)));
    let tensor = run(&plain, s.clone());
    assert_eq!(tensor.abstraction.route, "tensor");
    let text = include_str!("../data/carpark2d.toml")
        .replace("A = [[0.9, 0.0], [0.0, 0.9]]", "A = [[0.9, 1e-300], [0.0, 0.9]]");
    let nearly = ModelFile::parse(&text, "nearly-plain").unwrap();
    let truncated = run(&nearly, s.clone());
    s.truncation = 0.0;
    let full = run(&nearly, s);
    assert_eq!(full.abstraction.route, "sparse");
    let q = tensor.dfa.initial();
    for c in 0..256 {
        let cell = StateId::new(c);
        let t = tensor.synthesis.lower.get(q, cell);
        let f = full.synthesis.lower.get(q, cell);
        let tr = truncated.synthesis.lower.get(q, cell);
        assert!((t - f).abs() <= 1e-12, "cell {c}: tensor {t}, sparse {f}");
        assert!(tr <= f + 1e-12, "cell {c}: truncated {tr} > full {f}");
    }
}

#[test]
fn containing_and_best_in_eps_choices_follow_the_settings() {
    let file = load("carpark2d");
    let mut s = settings(&file, GriddingMode::Compatible, Some(vec![40, 40]), Some(10));
    s.initial_cell = CellChoice::Containing;
    assert_eq!(s.initial_cell, CellChoice::Containing);
    let r = run(&file, s);
    let i = &r.initial[0];
    assert_eq!(i.under(CellChoice::Containing), i.containing);
}

/// The robust domain of a linear model file: the domain proposition may fail exactly at the
/// cells within the relation's reach of a face of the state space; farther in it holds
/// surely; with `abstraction.labels = "interior"` it holds everywhere (not a guarantee).
#[test]
fn the_domain_may_be_left_exactly_within_the_reach_of_its_faces() {
    use gmdp_core::CellLocator;
    let file = load("my-robot");
    let cells = vec![60, 150];
    let s = settings(&file, GriddingMode::Exact, Some(cells), Some(1));
    let grid = linear::grid(&file, &s).unwrap();
    let delta = linear::delta(&file, &s, &grid).unwrap();
    let reach = linear::label_reach(&s, &delta).unwrap();
    let labels = linear::labelling(&file, &s, &grid, Some(reach.clone())).unwrap();
    let dom = labels.propositions().iter().position(|p| p == linear::DOMAIN_PROPOSITION).unwrap();
    let x = &file.model.state_space;
    let mut multi = [0usize; 2];
    let mut c = [0.0; 2];
    let (mut near, mut far) = (0, 0);
    for cell in 0..grid.n_cells() {
        grid.multi_index(StateId::new(cell), &mut multi);
        grid.cell_centre(StateId::new(cell), &mut c);
        let within = (0..2).any(|a| {
            let (lo, hi) = x.interval(a);
            c[a] - lo < reach[a] || hi - c[a] < reach[a]
        });
        assert_eq!(labels.status(dom, &multi).1, within, "cell {cell} at {c:?}");
        if within { near += 1 } else { far += 1 }
    }
    assert!(near > 0 && far > 0);
    let mut interior = s.clone();
    interior.conventions.faces = abstraction::labels::LabelFaces::Interior;
    let l2 = linear::labelling(&file, &interior, &grid, Some(reach)).unwrap();
    for cell in 0..grid.n_cells() {
        grid.multi_index(StateId::new(cell), &mut multi);
        assert!(!l2.status(dom, &multi).1);
    }
    assert!(!interior.guarantee() && interior.voids().iter().any(|v| v.contains("interior")));
    assert!(s.guarantee());
}

/// The coupled refinement never loses its cell while the state stays in the grid: the
/// relation's invariance holds for every noise value, so the successor cell it computes is
/// related to the new state (re-anchoring would reveal a wrong Ā or mean). Checked along
/// closed-loop runs of carpark2d in both gridding modes.
#[test]
fn the_coupled_cell_stays_related_along_closed_loop_runs() {
    use gmdp_core::Controller;
    let file = load("carpark2d");
    for mode in [GriddingMode::Exact, GriddingMode::Compatible] {
        let r = run(&file, settings(&file, mode, Some(vec![80, 80]), Some(20)));
        let rel = r.delta.relation.as_ref().expect("δ computed");
        let controller = linear::refined_controller(
            &file,
            Arc::new(r.abstraction.grid.clone()),
            Arc::new(r.dfa.clone()),
            Arc::new(r.synthesis.lower.clone()),
            Arc::new(r.synthesis.policy.clone()),
            r.abstraction.inputs.points().to_vec(),
            r.ball.clone(),
            CellChoice::BestInEps,
            Some(linear::coupling_rule(&file, &r.settings, &r.abstraction.grid, rel).unwrap()),
        );
        let system = linear::concrete_system(&file).unwrap();
        let (mut steps, mut left) = (0, 0);
        for run_id in 0..40u64 {
            let mut rng = gmdp_core::rng::seeded(1, run_id);
            let mut x = vec![-4.0, -5.0];
            let mut y = x.clone();
            let mut mem = controller.start(&x, &y);
            let mut u = vec![0.0; 2];
            let mut next = vec![0.0; 2];
            for _ in 0..30 {
                if !file.model.state_space.contains(&x) {
                    break;
                }
                controller.input(&mut mem, &x, &y, &mut u);
                system.sample_next(&x, &u, &[], &[], &[], &mut rng, &mut next);
                std::mem::swap(&mut x, &mut next);
                y.copy_from_slice(&x);
                steps += 1;
            }
            // The computed cell may leave the grid near its faces; inside, it is always related.
            assert_eq!(mem.reanchored_steps, 0, "{mode:?}, run {run_id}");
            left += mem.left_grid_steps;
        }
        assert!(steps > 100);
        assert!(left * 10 < steps, "{left} of {steps} steps left the grid");
    }
}
