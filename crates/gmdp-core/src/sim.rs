//! Closed-loop Monte Carlo of a gMDP under a state-feedback controller.
//!
//! Each episode `i` draws from its own stream (`ChaCha8Rng` seeded with the run seed, stream
//! `i`), so counts are bitwise identical at any thread count. An episode stops when the
//! output monitor decides (satisfied or violated), when the state leaves a region of
//! validity (the run is discarded, or counted as failure, per coordinate), or at the
//! horizon cap (counted as failure: a lower bound is never helped by undecided runs).
//!
//! Order within a time step `t`:
//! 1. the monitor reads `y_t = h(x_t)` (its verdict is kept even when the run is discarded);
//! 2. a coordinate of `x_t` with [`ExitAction::Discard`] outside its interval discards the run
//!    (the guarantee does not cover what follows; the paper's rule), recording the verdict of
//!    step 1;
//! 3. a satisfied verdict ends the run as a success (the semantics of `ψ₁ U ψ₂` only asks `ψ₂`
//!    now, whatever `ψ₁` says);
//! 4. a violated verdict, or a coordinate with [`ExitAction::Fail`] outside its interval (a safe
//!    set over states the outputs do not show), ends it as a failure;
//! 5. the controller gives `u_t` and `x_{t+1} ~ t(· | x_t, u_t)` is drawn.
//!
//! Two statistics come out of the counts ([`McSummary`]):
//!
//! - the paper's conditional one, `p_empirical = success / (success + failure)` over the runs
//!   that were not discarded;
//! - the **bounded** one, `p_bounded = (success + discarded while undecided + discarded at a
//!   satisfied step) / runs`, the empirical probability of the event the theorems bound: "ψ
//!   holds, or the run leaves its region of validity before ψ is decided". A run whose exit
//!   step also decides ψ (e.g. a longitudinal exit that makes the domain proposition false)
//!   counts with that verdict. A lower bound `p` of the guarantee must satisfy
//!   `p ≤ p_bounded` up to Monte-Carlo error, whatever fraction of runs is discarded.

use std::collections::BTreeMap;

use rand::RngExt;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::bellman::Par;
use crate::error::{CoreError, Result, check_dim};
use crate::gmdp::Gmdp;
use crate::region::AxisBox;

/// What an output monitor says about the trace so far.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// Not decided yet.
    Undecided,
    /// The specification holds on every continuation.
    Satisfied,
    /// The specification fails on every continuation.
    Violated,
}

/// A state-feedback controller, possibly with memory (e.g. the DFA state of a refined policy).
pub trait Controller: Sync {
    /// Per-episode memory.
    type Memory: Send;
    /// Memory at the start of an episode with state `x₀` and output `y₀`.
    fn start(&self, x: &[f64], y: &[f64]) -> Self::Memory;
    /// Writes `u_t` for state `x_t` and output `y_t`, updating the memory.
    fn input(&self, memory: &mut Self::Memory, x: &[f64], y: &[f64], u: &mut [f64]);
}

/// A memoryless controller given by a closure `(x, u_out)`.
pub struct FnController<F>(pub F);

impl<F: Fn(&[f64], &mut [f64]) + Sync> Controller for FnController<F> {
    type Memory = ();
    fn start(&self, _x: &[f64], _y: &[f64]) {}
    fn input(&self, _memory: &mut (), x: &[f64], _y: &[f64], u: &mut [f64]) {
        (self.0)(x, u)
    }
}

/// The constant controller `u ≡ value`.
#[derive(Clone, Debug)]
pub struct ConstController(pub Vec<f64>);

impl Controller for ConstController {
    type Memory = ();
    fn start(&self, _x: &[f64], _y: &[f64]) {}
    fn input(&self, _memory: &mut (), _x: &[f64], _y: &[f64], u: &mut [f64]) {
        u.copy_from_slice(&self.0)
    }
}

/// A monitor of the output trace.
pub trait Monitor: Sync {
    /// Per-episode memory.
    type Memory: Send;
    /// Memory and verdict after the first output `y₀`.
    fn start(&self, y: &[f64]) -> (Self::Memory, Verdict);
    /// Verdict after one more output.
    fn step(&self, memory: &mut Self::Memory, y: &[f64]) -> Verdict;
}

/// The reach-avoid specification `(safe ∧ ¬avoid) U target` over output boxes.
///
/// At each step: inside `target` → satisfied; else outside `safe` or inside an `avoid` box
/// → violated; else undecided (the semantics of `U`).
#[derive(Clone, Debug)]
pub struct ReachAvoid {
    /// Target region.
    pub target: AxisBox,
    /// Regions to avoid.
    pub avoid: Vec<AxisBox>,
    /// Safe region (`None`: everything is safe).
    pub safe: Option<AxisBox>,
}

impl ReachAvoid {
    fn verdict(&self, y: &[f64]) -> Verdict {
        if self.target.contains(y) {
            Verdict::Satisfied
        } else if self.safe.as_ref().is_some_and(|s| !s.contains(y))
            || self.avoid.iter().any(|a| a.contains(y))
        {
            Verdict::Violated
        } else {
            Verdict::Undecided
        }
    }
}

impl Monitor for ReachAvoid {
    type Memory = ();
    fn start(&self, y: &[f64]) -> ((), Verdict) {
        ((), self.verdict(y))
    }
    fn step(&self, _memory: &mut (), y: &[f64]) -> Verdict {
        self.verdict(y)
    }
}

/// What happens when a checked coordinate leaves its interval.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExitAction {
    /// The run is discarded (the model's guarantee does not cover it).
    Discard,
    /// The run counts as a failure.
    Fail,
}

/// One coordinate of a region of validity.
#[derive(Clone, Debug)]
pub struct ValidityAxis {
    /// Index into the (composed) state.
    pub state_axis: usize,
    /// Interval the coordinate must stay in.
    pub interval: (f64, f64),
    /// Name for reports, e.g. `"beta"`.
    pub name: String,
    /// Class for reports, e.g. `"lateral"`.
    pub class: String,
    /// What an exit does.
    pub action: ExitAction,
}

/// A region of validity: coordinates checked at every step, in order.
#[derive(Clone, Debug, Default)]
pub struct ValidityRegion {
    /// The checked coordinates; the first one violated decides.
    pub axes: Vec<ValidityAxis>,
}

impl ValidityRegion {
    /// The first listed coordinate with the given action that `x` violates.
    pub fn first_exit(&self, x: &[f64], action: ExitAction) -> Option<usize> {
        self.axes.iter().position(|a| {
            let v = x[a.state_axis];
            a.action == action && !(a.interval.0 <= v && v <= a.interval.1)
        })
    }
}

/// How the uncertain parameters θ are chosen for each episode.
#[derive(Clone, Debug)]
pub enum ParamChoice {
    /// The same θ in every episode.
    Fixed(Vec<f64>),
    /// θ drawn uniformly from the box once per episode (from the episode's stream).
    UniformPerRun(AxisBox),
}

/// Settings of a Monte-Carlo run.
#[derive(Clone, Debug)]
pub struct McConfig {
    /// Number of episodes (> 0).
    pub runs: u64,
    /// Seed of the generator; episode `i` uses stream `i`.
    pub seed: u64,
    /// Maximum number of steps of an episode.
    pub horizon: usize,
    /// Parallelism.
    pub par: Par,
    /// θ per episode.
    pub params: ParamChoice,
}

/// How one episode ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// The monitor said satisfied at step `steps`.
    Satisfied {
        /// Step at which it was decided.
        steps: usize,
    },
    /// The monitor said violated, or a `Fail` validity coordinate was left.
    Violated {
        /// Step at which it was decided.
        steps: usize,
    },
    /// A `Discard` validity coordinate was left.
    Discarded {
        /// Step at which it happened.
        steps: usize,
        /// Index into [`ValidityRegion::axes`].
        axis: usize,
        /// The monitor's verdict after reading the output of that step.
        verdict: Verdict,
    },
    /// Undecided at the horizon cap (counted as failure).
    HorizonReached,
}

/// Counts of a Monte-Carlo run.
#[derive(Clone, Debug, PartialEq)]
pub struct McSummary {
    /// Episodes run.
    pub runs: u64,
    /// Satisfied episodes.
    pub success: u64,
    /// Violated episodes, including those undecided at the horizon.
    pub failure: u64,
    /// Of `failure`, those undecided at the horizon.
    pub horizon_reached: u64,
    /// Discarded episodes.
    pub discarded: u64,
    /// Discards per validity coordinate name.
    pub discarded_by_axis: BTreeMap<String, u64>,
    /// Discards per validity class.
    pub discarded_by_class: BTreeMap<String, u64>,
    /// `success / (success + failure)`, `None` when every run was discarded.
    pub p_empirical: Option<f64>,
    /// 95 % Wilson interval of `p_empirical`.
    pub ci95: Option<(f64, f64)>,
    /// Of `discarded`, the runs whose exit step left the specification undecided.
    pub discarded_undecided: u64,
    /// Of `discarded`, the runs whose exit step satisfied the specification.
    pub discarded_satisfied: u64,
    /// Of `discarded`, the runs whose exit step violated the specification.
    pub discarded_violated: u64,
    /// `(success + discarded_undecided + discarded_satisfied) / runs`: the empirical
    /// probability of "ψ holds, or the run leaves its region of validity before ψ is
    /// decided", the event a guarantee bounds (see the module docs).
    pub p_bounded: f64,
    /// 95 % Wilson interval of `p_bounded`.
    pub ci95_bounded: (f64, f64),
}

impl McSummary {
    /// The numerator of [`McSummary::p_bounded`].
    pub fn bounded_successes(&self) -> u64 {
        self.success + self.discarded_undecided + self.discarded_satisfied
    }
}

/// A simulated trajectory (for figures).
#[derive(Clone, Debug)]
pub struct Trajectory {
    /// States `x₀, x₁, …`.
    pub states: Vec<Vec<f64>>,
    /// Outputs `y₀, y₁, …`.
    pub outputs: Vec<Vec<f64>>,
    /// How it ended.
    pub outcome: Outcome,
}

/// The 95 % Wilson score interval for `successes` out of `n` (`None` when `n` is 0).
///
/// It always contains the estimate `successes / n`, and its ends are exactly 0 at no success
/// and exactly 1 at all successes (where the formula's two terms cancel; in floating point
/// they leave a residue of order 10⁻¹⁹ that would put the lower end above the estimate).
pub fn wilson_interval(successes: u64, n: u64) -> Option<(f64, f64)> {
    if n == 0 {
        return None;
    }
    let successes = successes.min(n);
    let z = 1.959_963_984_540_054;
    let n_f = n as f64;
    let p = successes as f64 / n_f;
    let denom = 1.0 + z * z / n_f;
    let centre = (p + z * z / (2.0 * n_f)) / denom;
    let half = z * (p * (1.0 - p) / n_f + z * z / (4.0 * n_f * n_f)).sqrt() / denom;
    let lo = if successes == 0 { 0.0 } else { (centre - half).clamp(0.0, p) };
    let hi = if successes == n { 1.0 } else { (centre + half).clamp(p, 1.0) };
    Some((lo, hi))
}

fn check_system(system: &Gmdp, x0: &[f64]) -> Result<()> {
    check_dim("initial state", system.state_dim(), x0.len())?;
    if system.observation_dim() != 0 || system.disturbance_dim() != 0 {
        return Err(CoreError::DimensionMismatch {
            field: "closed-loop system observation/disturbance",
            expected: 0,
            got: system.observation_dim() + system.disturbance_dim(),
        });
    }
    Ok(())
}

fn episode_rng(seed: u64, run: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(run);
    rng
}

fn draw_params(choice: &ParamChoice, rng: &mut ChaCha8Rng) -> Vec<f64> {
    match choice {
        ParamChoice::Fixed(t) => t.clone(),
        ParamChoice::UniformPerRun(b) => (0..b.dim())
            .map(|a| {
                let (lo, hi) = b.interval(a);
                lo + (hi - lo) * rng.random::<f64>()
            })
            .collect(),
    }
}

#[allow(clippy::too_many_arguments)]
fn episode<C: Controller, M: Monitor>(
    system: &Gmdp,
    x0: &[f64],
    controller: &C,
    monitor: &M,
    validity: Option<&ValidityRegion>,
    horizon: usize,
    params: &ParamChoice,
    rng: &mut ChaCha8Rng,
    mut record: Option<&mut Trajectory>,
) -> Outcome {
    let theta = draw_params(params, rng);
    let n = system.state_dim();
    let mut x = x0.to_vec();
    let mut next = vec![0.0; n];
    let mut y = vec![0.0; system.output().output_dim()];
    let mut u = vec![0.0; system.input_dim()];
    let mut controller_memory = None;
    let mut monitor_memory = None;
    for t in 0..=horizon {
        system.output_of(&x, &mut y);
        if let Some(rec) = record.as_deref_mut() {
            rec.states.push(x.clone());
            rec.outputs.push(y.clone());
        }
        let verdict = match monitor_memory.as_mut() {
            None => {
                let (m, v) = monitor.start(&y);
                monitor_memory = Some(m);
                v
            }
            Some(m) => monitor.step(m, &y),
        };
        if let Some(v) = validity
            && let Some(axis) = v.first_exit(&x, ExitAction::Discard)
        {
            return Outcome::Discarded { steps: t, axis, verdict };
        }
        if verdict == Verdict::Satisfied {
            return Outcome::Satisfied { steps: t };
        }
        if verdict == Verdict::Violated
            || validity.is_some_and(|v| v.first_exit(&x, ExitAction::Fail).is_some())
        {
            return Outcome::Violated { steps: t };
        }
        if t == horizon {
            break;
        }
        let mem = controller_memory.get_or_insert_with(|| controller.start(&x, &y));
        controller.input(mem, &x, &y, &mut u);
        system.sample_next(&x, &u, &[], &[], &theta, rng, &mut next);
        std::mem::swap(&mut x, &mut next);
    }
    Outcome::HorizonReached
}

/// Runs `config.runs` independent episodes from `x0` and counts their outcomes.
///
/// `system` must be closed (no observation, no external disturbance): an interconnection
/// built by [`crate::interconnect::interconnect`].
pub fn run_monte_carlo<C: Controller, M: Monitor>(
    system: &Gmdp,
    x0: &[f64],
    controller: &C,
    monitor: &M,
    validity: Option<&ValidityRegion>,
    config: &McConfig,
) -> Result<McSummary> {
    check_system(system, x0)?;
    if config.runs == 0 {
        return Err(CoreError::OutOfRange { field: "runs", value: 0.0, range: "[1, ∞)" });
    }
    if let ParamChoice::Fixed(t) = &config.params {
        check_dim("parameters θ", system.param_dim(), t.len())?;
    }
    let one = |run: u64| {
        let mut rng = episode_rng(config.seed, run);
        episode(
            system,
            x0,
            controller,
            monitor,
            validity,
            config.horizon,
            &config.params,
            &mut rng,
            None,
        )
    };
    let outcomes: Vec<Outcome> = match config.par {
        Par::Seq => (0..config.runs).map(one).collect(),
        Par::Rayon => (0..config.runs).into_par_iter().map(one).collect(),
    };
    Ok(summarise(&outcomes, validity))
}

/// One recorded episode (stream `run` of `seed`), e.g. for trajectory plots.
pub fn simulate_trajectory<C: Controller, M: Monitor>(
    system: &Gmdp,
    x0: &[f64],
    controller: &C,
    monitor: &M,
    validity: Option<&ValidityRegion>,
    horizon: usize,
    params: &ParamChoice,
    seed: u64,
    run: u64,
) -> Result<Trajectory> {
    check_system(system, x0)?;
    let mut rng = episode_rng(seed, run);
    let mut traj =
        Trajectory { states: Vec::new(), outputs: Vec::new(), outcome: Outcome::HorizonReached };
    traj.outcome = episode(
        system,
        x0,
        controller,
        monitor,
        validity,
        horizon,
        params,
        &mut rng,
        Some(&mut traj),
    );
    Ok(traj)
}

fn summarise(outcomes: &[Outcome], validity: Option<&ValidityRegion>) -> McSummary {
    let mut s = McSummary {
        runs: outcomes.len() as u64,
        success: 0,
        failure: 0,
        horizon_reached: 0,
        discarded: 0,
        discarded_by_axis: BTreeMap::new(),
        discarded_by_class: BTreeMap::new(),
        p_empirical: None,
        ci95: None,
        discarded_undecided: 0,
        discarded_satisfied: 0,
        discarded_violated: 0,
        p_bounded: 0.0,
        ci95_bounded: (0.0, 1.0),
    };
    if let Some(v) = validity {
        for a in &v.axes {
            if a.action == ExitAction::Discard {
                s.discarded_by_axis.entry(a.name.clone()).or_insert(0);
                s.discarded_by_class.entry(a.class.clone()).or_insert(0);
            }
        }
    }
    for o in outcomes {
        match *o {
            Outcome::Satisfied { .. } => s.success += 1,
            Outcome::Violated { .. } => s.failure += 1,
            Outcome::HorizonReached => {
                s.failure += 1;
                s.horizon_reached += 1;
            }
            Outcome::Discarded { axis, verdict, .. } => {
                s.discarded += 1;
                match verdict {
                    Verdict::Undecided => s.discarded_undecided += 1,
                    Verdict::Satisfied => s.discarded_satisfied += 1,
                    Verdict::Violated => s.discarded_violated += 1,
                }
                let a = &validity.expect("discard needs a validity region").axes[axis];
                *s.discarded_by_axis.entry(a.name.clone()).or_insert(0) += 1;
                *s.discarded_by_class.entry(a.class.clone()).or_insert(0) += 1;
            }
        }
    }
    let decided = s.success + s.failure;
    if decided > 0 {
        s.p_empirical = Some(s.success as f64 / decided as f64);
        s.ci95 = wilson_interval(s.success, decided);
    }
    if s.runs > 0 {
        let k = s.bounded_successes();
        s.p_bounded = k as f64 / s.runs as f64;
        s.ci95_bounded = wilson_interval(k, s.runs).unwrap_or((0.0, 1.0));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::LinearDynamics;
    use crate::noise::{Covariance, Noise};
    use nalgebra::DMatrix;
    use std::sync::Arc;

    fn random_walk() -> Gmdp {
        let dynamics = LinearDynamics::new(DMatrix::from_element(1, 1, 1.0))
            .unwrap()
            .with_input(DMatrix::from_element(1, 1, 1.0))
            .unwrap();
        Gmdp::builder(
            "walk",
            Arc::new(dynamics),
            Noise::Gaussian(Covariance::from_std_devs(&[1.0]).unwrap()),
        )
        .state_space(AxisBox::new(vec![-10.0], vec![10.0]).unwrap())
        .input_space(AxisBox::new(vec![-1.0], vec![1.0]).unwrap())
        .build()
        .unwrap()
    }

    fn setup() -> (Gmdp, ReachAvoid, ValidityRegion) {
        let monitor = ReachAvoid {
            target: AxisBox::new(vec![3.0], vec![10.0]).unwrap(),
            avoid: vec![AxisBox::new(vec![-10.0], vec![-3.0]).unwrap()],
            safe: None,
        };
        let validity = ValidityRegion {
            axes: vec![ValidityAxis {
                state_axis: 0,
                interval: (-2.5, 100.0),
                name: "x".into(),
                class: "left".into(),
                action: ExitAction::Discard,
            }],
        };
        (random_walk(), monitor, validity)
    }

    #[test]
    fn counts_identical_at_one_and_two_threads() {
        let (system, monitor, validity) = setup();
        let config = McConfig {
            runs: 2000,
            seed: 42,
            horizon: 50,
            par: Par::Rayon,
            params: ParamChoice::Fixed(vec![]),
        };
        let ctrl = ConstController(vec![0.2]);
        let run_with = |threads: usize| {
            rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(|| {
                run_monte_carlo(&system, &[0.0], &ctrl, &monitor, Some(&validity), &config).unwrap()
            })
        };
        let one = run_with(1);
        let two = run_with(2);
        let seq = run_monte_carlo(
            &system,
            &[0.0],
            &ctrl,
            &monitor,
            Some(&validity),
            &McConfig { par: Par::Seq, ..config.clone() },
        )
        .unwrap();
        assert_eq!(one, two);
        assert_eq!(one, seq);
        assert_eq!(one.success + one.failure + one.discarded, 2000);
        assert!(one.discarded > 0 && one.success > 0);
        assert_eq!(one.discarded_by_class["left"], one.discarded);
        let (lo, hi) = one.ci95.unwrap();
        let p = one.p_empirical.unwrap();
        assert!(lo < p && p < hi);
    }

    #[test]
    fn wilson_interval_holds_the_estimate_and_is_exact_at_the_ends() {
        for n in [1u64, 2, 3, 7, 10, 300, 1000, 12345] {
            for k in 0..=n.min(400) {
                let (lo, hi) = wilson_interval(k, n).unwrap();
                let p = k as f64 / n as f64;
                assert!(0.0 <= lo && lo <= p && p <= hi && hi <= 1.0, "{k}/{n}: [{lo}, {hi}]");
            }
            assert_eq!(wilson_interval(0, n).unwrap().0, 0.0, "no success of {n}");
            assert_eq!(wilson_interval(n, n).unwrap().1, 1.0, "all {n} successes");
        }
        assert_eq!(wilson_interval(0, 0), None);
    }

    #[test]
    fn wilson_interval_known_value() {
        // 8 of 10: Wilson interval (0.4902, 0.9433).
        let (lo, hi) = wilson_interval(8, 10).unwrap();
        assert!((lo - 0.4902).abs() < 1e-4 && (hi - 0.9433).abs() < 1e-4);
        assert!(wilson_interval(0, 0).is_none());
    }

    #[test]
    fn rejects_zero_runs() {
        let (system, monitor, _) = setup();
        let config = McConfig {
            runs: 0,
            seed: 1,
            horizon: 5,
            par: Par::Seq,
            params: ParamChoice::Fixed(vec![]),
        };
        assert!(
            run_monte_carlo(&system, &[0.0], &ConstController(vec![0.0]), &monitor, None, &config)
                .is_err()
        );
    }

    #[test]
    fn trajectory_matches_summary_stream() {
        let (system, monitor, validity) = setup();
        let traj = simulate_trajectory(
            &system,
            &[0.0],
            &ConstController(vec![1.0]),
            &monitor,
            Some(&validity),
            50,
            &ParamChoice::Fixed(vec![]),
            3,
            0,
        )
        .unwrap();
        assert_eq!(traj.states.len(), traj.outputs.len());
        assert!(!matches!(traj.outcome, Outcome::HorizonReached) || traj.states.len() == 51);
    }
}
