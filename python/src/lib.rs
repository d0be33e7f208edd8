//! # surrogate_synthesis._surrogate: the Python bindings (PyO3, abi3)
//!
//! The pipeline from Python: load a model file, a contract file or a named scenario
//! ([`load`]), check it ([`Model::check`]), synthesise a controller on a linear model file
//! or a contract file ([`Model::synthesize`]) or the intersection
//! ([`Model::synthesize_intersection`]), results as NumPy arrays shaped like the grid, with
//! the refined controller ([`Synthesis::controller`]), and simulate the closed loop
//! ([`Model::simulate`], [`Synthesis::simulate`]); the relation checks of a surrogate
//! ([`Model::inclusion`], [`Model::delta1`], [`Model::delta2`] over an array of states,
//! [`Model::deltas`], [`Model::delta3`]).
//!
//! Every number comes from the same functions the `surrogate` command line calls (the
//! `surrogate` library crate over `pipeline`), and every dict is the command line's JSON
//! object parsed by Python's `json` module, so the floats are the same to the bit. Errors of
//! the user's input raise `ValueError` with the command line's one-line message (without the
//! `surrogate: error: ` prefix); other failures raise `RuntimeError`.
//!
//! The heavy work runs with the GIL released (`Python::detach`); a progress callback is
//! called after every sweep of the value iteration with the GIL held, after
//! `Python::check_signals`, so that Ctrl-C (or any signal whose handler raises) stops a long
//! synthesis at the next sweep with `KeyboardInterrupt`.

// The Python methods take the command line's options as keyword arguments.
#![allow(clippy::too_many_arguments)]
#![warn(rust_2018_idioms, unsafe_op_in_unsafe_fn)]

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use abstraction::MemoryLimit;
use numpy::ndarray::{ArrayD, IxDyn};
use numpy::{PyArray, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use serde_json::{Value, json};

use gmdp_core::{Controller as _, DfaStateId, StateId};
use pipeline::contract::ContractFile;
use pipeline::linear::{self, Run, Settings};
use pipeline::modelfile::ModelFile;
use pipeline::soundness::RefinementKind;
use pipeline::surrogate as sc;
use scenarios::intersection::Intersection;
use scenarios::intersection::file::IntersectionFile;
use scenarios::registry::{self, AnyModelFile, Source};
use surrogate::common;
use surrogate::simulate::contract::Synthesised;
use synth::{CellChoice, RefinedController, RefinedMemory};

// ---------------------------------------------------------------------------------------
// Errors

/// The command line's one-line form of an error message (`common::print_error_line`
/// without the program name).
fn one_line(message: &str) -> String {
    message
        .lines()
        .map(str::trim)
        .filter(|l| {
            !l.is_empty() && !l.starts_with("Usage:") && !l.starts_with("For more information")
        })
        .collect::<Vec<_>>()
        .join(" ")
}

/// An error of the library as a Python exception: `ValueError` for the user's input (exit
/// code 2 of the command line), `RuntimeError` otherwise, with the command line's message.
fn py_err(e: anyhow::Error) -> PyErr {
    let message = one_line(&format!("{e:#}"));
    if common::is_input_error(&e) {
        PyValueError::new_err(message)
    } else {
        PyRuntimeError::new_err(message)
    }
}

/// The message clap gives for a value its parser refuses (`--flag <FLAG>`).
fn flag_err(flag: &str, given: &str, reason: &str) -> PyErr {
    let upper = flag.to_uppercase().replace('-', "_");
    PyValueError::new_err(format!("invalid value '{given}' for '--{flag} <{upper}>': {reason}"))
}

/// Runs a command-line value parser on the text of a Python value.
fn parsed<T>(
    flag: &str,
    given: Option<String>,
    parser: fn(&str) -> Result<T, String>,
) -> PyResult<Option<T>> {
    match given {
        None => Ok(None),
        Some(text) => parser(&text).map(Some).map_err(|e| flag_err(flag, &text, &e)),
    }
}

/// A float as the command line would read it back (shortest round-trip form).
fn float_text(x: f64) -> String {
    format!("{x}")
}

fn cells_text(cells: &Option<Vec<i64>>) -> Option<String> {
    cells.as_ref().map(|c| c.iter().map(i64::to_string).collect::<Vec<_>>().join(","))
}

fn memory_gib(g: f64) -> PyResult<f64> {
    let text = float_text(g);
    common::parse_gib(&text).map_err(|e| flag_err("memory-limit-gib", &text, &e))
}

// ---------------------------------------------------------------------------------------
// JSON to Python

/// A JSON value as Python objects, through Python's `json` module (the floats read back
/// exactly as the command line's `--json` prints them).
fn to_py(py: Python<'_>, v: &Value) -> PyResult<Py<PyAny>> {
    let text = serde_json::to_string(v).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    let json = py.import("json")?;
    Ok(json.call_method1("loads", (text,))?.unbind())
}

// ---------------------------------------------------------------------------------------
// Progress and Ctrl-C

/// The observer of a synthesis run from Python: after every sweep it takes the GIL, checks
/// for signals (a pending `KeyboardInterrupt` is kept) and calls the progress callback with a
/// dict; a kept error aborts the value iteration at the next checkpoint hook, which is asked
/// for after every sweep (the checkpoint itself only borrows the iteration state).
struct PyObserver {
    callback: Option<Py<PyAny>>,
    /// Whether `callback` is a tqdm bar of our own (closed after the run).
    close: bool,
    error: Option<PyErr>,
    sweeps: usize,
}

impl PyObserver {
    /// The observer of a run: `progress` is a callable, `False` (no progress), or `None`
    /// (the default: a tqdm bar through `surrogate_synthesis.tqdm_progress()` when tqdm is
    /// installed, else nothing; the bar is closed after the run).
    fn new(py: Python<'_>, progress: Option<Py<PyAny>>) -> PyResult<Self> {
        let given = match progress {
            Some(p) if p.bind(py).is_instance_of::<pyo3::types::PyBool>() => {
                if p.bind(py).is_truthy()? {
                    None
                } else {
                    return Ok(Self { callback: None, close: false, error: None, sweeps: 0 });
                }
            }
            other => other,
        };
        if let Some(cb) = given {
            return Ok(Self { callback: Some(cb), close: false, error: None, sweeps: 0 });
        }
        let bar = py.import("surrogate_synthesis")?.call_method0("tqdm_progress")?;
        let callback = (!bar.is_none()).then(|| bar.unbind());
        let close = callback.is_some();
        Ok(Self { callback, close, error: None, sweeps: 0 })
    }

    /// Closes the tqdm bar the observer opened itself; returns the error that stopped the
    /// run, if any.
    fn finish(&mut self, py: Python<'_>) -> Option<PyErr> {
        if self.close
            && let Some(cb) = &self.callback
            && let Err(e) = cb.call_method0(py, "close")
            && self.error.is_none()
        {
            self.error = Some(e);
        }
        self.error.take()
    }
}

/// The reason given to the value iteration when Python asked it to stop.
const STOPPED: &str = "stopped from Python (an exception in the progress callback or a signal)";

impl synth::Observer for PyObserver {
    fn on_sweep(&mut self, event: &synth::SweepEvent) {
        self.sweeps += 1;
        if self.error.is_some() {
            return;
        }
        let result = Python::attach(|py| -> PyResult<()> {
            py.check_signals()?;
            if let Some(cb) = &self.callback {
                let d = PyDict::new(py);
                d.set_item("bound", format!("{:?}", event.bound).to_lowercase())?;
                d.set_item("scc", event.scc)?;
                d.set_item("n_sccs", event.n_sccs)?;
                d.set_item("sweep", event.sweep)?;
                d.set_item("residual", event.residual)?;
                d.set_item("sweeps_total", self.sweeps)?;
                cb.call1(py, (d,))?;
            }
            Ok(())
        });
        if let Err(e) = result {
            self.error = Some(e);
        }
    }

    fn checkpoint_every(&self) -> Option<usize> {
        Some(1)
    }

    fn on_checkpoint(&mut self, _checkpoint: &synth::Checkpoint<'_>) -> Result<(), String> {
        match self.error {
            Some(_) => Err(STOPPED.into()),
            None => Ok(()),
        }
    }
}

// ---------------------------------------------------------------------------------------
// Models

/// A loaded model: a linear model file, the intersection (built in or a file of its
/// template) or a contract file.
#[pyclass(module = "surrogate_synthesis._surrogate", frozen)]
struct Model {
    source: Source,
    /// The scenario name it was loaded by, if any.
    scenario: Option<String>,
    /// The path it was loaded from, if any.
    path: Option<PathBuf>,
}

/// Loads a model: exactly one of a named scenario (`intersection`, `carpark1d`,
/// `carpark2d`, `carpark2d-36`, `package-delivery`), a path to a model or contract file, or
/// the TOML text of one (`origin` names it in messages).
#[pyfunction]
#[pyo3(signature = (scenario=None, *, path=None, text=None, origin=None))]
fn load(
    scenario: Option<String>,
    path: Option<PathBuf>,
    text: Option<String>,
    origin: Option<String>,
) -> PyResult<Model> {
    let source = match (&scenario, &path, &text) {
        (_, _, Some(_)) if scenario.is_some() || path.is_some() => {
            return Err(PyValueError::new_err("give one of scenario, path or text, not several"));
        }
        (_, _, Some(t)) => {
            let origin = origin.unwrap_or_else(|| "<text>".into());
            match AnyModelFile::parse(t, &origin).map_err(|e| py_err(e.into()))? {
                AnyModelFile::Linear(file) => Source::Linear { file, text: t.clone() },
                AnyModelFile::Intersection(f) => Source::Intersection(Some(f)),
                AnyModelFile::Contract(f) => Source::Contract(f),
            }
        }
        _ => {
            registry::resolve(scenario.as_deref(), path.as_deref()).map_err(|e| py_err(e.into()))?
        }
    };
    Ok(Model { source, scenario, path })
}

/// The linear model file of a model, or the error naming the method for the others.
fn linear_of<'a>(model: &'a Model, what: &str) -> PyResult<(&'a ModelFile, &'a str)> {
    match &model.source {
        Source::Linear { file, text } => Ok((file, text)),
        Source::Intersection(_) => Err(PyValueError::new_err(format!(
            "{what}: the intersection runs with synthesize_intersection() (the command line's `surrogate {what} --scenario intersection`)"
        ))),
        Source::Contract(_) => Err(PyValueError::new_err(format!(
            "{what}: implemented for linear model files in the Python package; contract files run with `surrogate {what} --model FILE`"
        ))),
    }
}

#[pymethods]
impl Model {
    /// `linear`, `intersection` or `contract`.
    #[getter]
    fn kind(&self) -> &'static str {
        match &self.source {
            Source::Linear { .. } => "linear",
            Source::Intersection(_) => "intersection",
            Source::Contract(_) => "contract",
        }
    }

    /// The model's name (the file's `name`, or `intersection`).
    #[getter]
    fn name(&self) -> String {
        match &self.source {
            Source::Linear { file, .. } => file.name.clone(),
            Source::Intersection(f) => {
                f.as_ref().map_or("intersection".to_string(), |f| f.name.clone())
            }
            Source::Contract(f) => f.name.clone(),
        }
    }

    /// Where it came from (the path, the shipped file's name, or the `origin` of the text).
    #[getter]
    fn origin(&self) -> String {
        match &self.source {
            Source::Linear { file, .. } => file.origin.clone(),
            Source::Intersection(f) => {
                f.as_ref().map_or("data/intersection.toml".to_string(), |f| f.origin.clone())
            }
            Source::Contract(f) => f.origin.clone(),
        }
    }

    fn __repr__(&self) -> String {
        format!("Model(kind={:?}, name={:?}, origin={:?})", self.kind(), self.name(), self.origin())
    }

    /// `surrogate check`: grid, memory estimate, DFA, labels, relation, problems (a dict;
    /// the command line's exit code 2 on problems is the non-empty `problems` list here).
    #[pyo3(signature = (*, cells=None, gridding=None, eps=None, memory_limit_gib=8.0))]
    fn check(
        &self,
        py: Python<'_>,
        cells: Option<Vec<i64>>,
        gridding: Option<String>,
        eps: Option<f64>,
        memory_limit_gib: f64,
    ) -> PyResult<Py<PyAny>> {
        let args = surrogate::check::Args {
            scenario: self.scenario.clone(),
            model: self.path.clone(),
            cells: parsed("cells", cells_text(&cells), common::parse_count_list)?,
            gridding,
            eps: parsed("eps", eps.map(float_text), common::parse_nonnegative)?,
            reading: None,
            memory_limit_gib: memory_gib(memory_limit_gib)?,
            json: true,
        };
        let source = &self.source;
        let report = py
            .detach(|| match source {
                Source::Linear { file, .. } => surrogate::check::check_linear(&args, file),
                Source::Intersection(f) => {
                    surrogate::check::check_intersection(&args, f.as_deref())
                }
                Source::Contract(f) => surrogate::check::contract::check(&args, f),
            })
            .map_err(py_err)?;
        to_py(py, &report.0)
    }

    /// `surrogate synth` on a linear model file or a contract file: a [`Synthesis`] with the
    /// arrays, the refined controller and its Monte Carlo.
    #[pyo3(signature = (*, cells=None, gridding=None, eps=None, delta=None, initial=None,
        refinement=None, label_reach=None, first_letter=None, sweeps=None, threshold=None,
        max_sweeps=None, upper_bound=false, memory_limit_gib=8.0, ignore_quirks=false,
        progress=None))]
    fn synthesize(
        &self,
        py: Python<'_>,
        cells: Option<Vec<i64>>,
        gridding: Option<String>,
        eps: Option<f64>,
        delta: Option<String>,
        initial: Option<String>,
        refinement: Option<String>,
        label_reach: Option<String>,
        first_letter: Option<String>,
        sweeps: Option<i64>,
        threshold: Option<f64>,
        max_sweeps: Option<i64>,
        upper_bound: bool,
        memory_limit_gib: f64,
        ignore_quirks: bool,
        progress: Option<Py<PyAny>>,
    ) -> PyResult<Synthesis> {
        if let Source::Intersection(_) = &self.source {
            linear_of(self, "synth")?;
        }
        let mut args = synth_args(
            self,
            cells,
            gridding,
            eps,
            delta,
            initial,
            refinement,
            label_reach,
            first_letter,
            sweeps,
            threshold,
            max_sweeps,
            upper_bound,
            memory_limit_gib,
        )?;
        args.ignore_quirks = ignore_quirks;
        let mut obs = PyObserver::new(py, progress)?;
        if let Source::Contract(file) = &self.source {
            return synthesize_contract(py, file, &args, obs);
        }
        let (file, _text) = linear_of(self, "synth")?;
        let overrides = surrogate::synth::model_overrides(&args, file).map_err(py_err)?;
        let settings = Settings::resolve(file, &overrides).map_err(|e| py_err(e.into()))?;
        let start = Instant::now();
        let limit = MemoryLimit::gib(args.memory_limit_gib);
        // The run's operator is not `Send`: the summary and the parts the result keeps are
        // taken out before the GIL is taken back (the operator is dropped with the rest).
        let outcome = py.detach(|| -> anyhow::Result<(Value, Shared)> {
            let run = linear::run(file, settings, limit, &mut obs, None)?;
            let mut summary = surrogate::synth::model_summary(
                file,
                &run,
                &args,
                false,
                start.elapsed().as_secs_f64(),
            );
            let obj = summary.as_object_mut().expect("the summary is an object");
            obj.insert("resumed_at_sweep".into(), Value::Null);
            obj.insert("sweeps_this_run".into(), json!(obs.sweeps));
            obj.insert("checkpoints_written".into(), Value::Null);
            let shared = Shared::of(file.clone(), run);
            Ok((summary, shared))
        });
        if let Some(e) = obs.finish(py) {
            return Err(e);
        }
        let (summary, shared) = outcome.map_err(py_err)?;
        let parts = Parts {
            grid: shared.grid.clone(),
            dfa_initial: shared.dfa.initial().index(),
            n_q: shared.dfa.n_states(),
            inputs: shared.inputs.clone(),
        };
        let (lower, upper, policy) =
            (&shared.synthesis.lower, shared.synthesis.upper.as_ref(), &shared.synthesis.policy);
        let arrays = Arrays::new(py, &parts, lower, upper, policy)?;
        Synthesis::new(py, summary, parts, arrays, Some(Arc::new(shared)), None)
    }

    /// `surrogate synth --scenario intersection` (or a file of its template): a
    /// [`Synthesis`] with the value arrays over (v_A, s_A, v_S, s_S), the refined controller
    /// of the 9-D closed loop (`controller()`) and its Monte Carlo (`simulate()`, the
    /// command line's `simulate --controller policy:DIR` on the folder `--save` writes).
    #[pyo3(signature = (*, cells=None, gridding=None, eps=None, delta=None, initial=None,
        reading=None, labels=None, refinement=None, label_reach=None, first_letter=None,
        sweeps=None, threshold=None, max_sweeps=None, upper_bound=false, memory_limit_gib=8.0,
        progress=None))]
    fn synthesize_intersection(
        &self,
        py: Python<'_>,
        cells: Option<Vec<i64>>,
        gridding: Option<String>,
        eps: Option<f64>,
        delta: Option<String>,
        initial: Option<String>,
        reading: Option<String>,
        labels: Option<String>,
        refinement: Option<String>,
        label_reach: Option<String>,
        first_letter: Option<String>,
        sweeps: Option<i64>,
        threshold: Option<f64>,
        max_sweeps: Option<i64>,
        upper_bound: bool,
        memory_limit_gib: f64,
        progress: Option<Py<PyAny>>,
    ) -> PyResult<Synthesis> {
        let Source::Intersection(file) = &self.source else {
            return Err(PyValueError::new_err(format!(
                "synthesize_intersection: {} is a {} model; use synthesize()",
                self.origin(),
                self.kind()
            )));
        };
        let mut args = synth_args(
            self,
            cells,
            gridding,
            eps,
            delta,
            initial,
            refinement,
            label_reach,
            first_letter,
            sweeps,
            threshold,
            max_sweeps,
            upper_bound,
            memory_limit_gib,
        )?;
        args.reading = parsed("reading", reading, common::parse_reading)?;
        args.labels = labels;
        let mut obs = PyObserver::new(py, progress)?;
        let file = file.as_deref();
        let outcome =
            py.detach(|| -> anyhow::Result<(Value, Parts, synth::Synthesis, CaseShared)> {
                let run = surrogate::synth::intersection_run(&args, file, &mut obs)?;
                let parts = Parts {
                    grid: run.prepared.abstraction.grid.clone(),
                    dfa_initial: run.dfa.initial().index(),
                    n_q: run.dfa.n_states(),
                    inputs: run.prepared.abstraction.inputs.points().to_vec(),
                };
                let case = CaseShared::intersection(&run, file)?;
                let surrogate::synth::IntersectionRun { summary, result, .. } = run;
                Ok((summary, parts, result, case))
            });
        if let Some(e) = obs.finish(py) {
            return Err(e);
        }
        let (summary, parts, result, case) = outcome.map_err(py_err)?;
        let arrays = Arrays::new(py, &parts, &result.lower, result.upper.as_ref(), &result.policy)?;
        drop(result);
        Synthesis::new(py, summary, parts, arrays, None, Some(Arc::new(case)))
    }

    /// `surrogate simulate` on a linear model file (`controller`: `synth`, the default,
    /// `const:u1,…` or `policy:DIR`); the dict of one initial state, or `{"results": [...]}`
    /// for `x0="all"`.
    ///
    /// On a contract file (`simulate --model FILE`): the object with one entry per selected
    /// initial state in `initial_states` (default `x0="all"`). On the intersection
    /// (`simulate --scenario intersection`): a constant input (`const:U`, the default
    /// `const:0`) or a saved controller (`policy:DIR`), with `reading` and `discard`.
    #[pyo3(signature = (*, x0=None, controller=None, runs=None, seed=None, theta="nominal".to_string(),
        horizon=None, cells=None, gridding=None, sweeps=None, memory_limit_gib=8.0,
        refinement=None, reading=None, discard=None))]
    fn simulate(
        &self,
        py: Python<'_>,
        x0: Option<String>,
        controller: Option<String>,
        runs: Option<i64>,
        seed: Option<u64>,
        theta: String,
        horizon: Option<i64>,
        cells: Option<Vec<i64>>,
        gridding: Option<String>,
        sweeps: Option<i64>,
        memory_limit_gib: f64,
        refinement: Option<String>,
        reading: Option<String>,
        discard: Option<String>,
    ) -> PyResult<Py<PyAny>> {
        let all = x0.as_deref() == Some("all");
        let args = surrogate::simulate::Args {
            scenario: self.scenario.clone(),
            model: self.path.clone(),
            x0,
            controller,
            runs: parsed("runs", runs.map(|r| r.to_string()), common::parse_positive_u64)?,
            seed,
            reading: parsed("reading", reading, common::parse_reading)?,
            discard: parsed("discard", discard, common::parse_discard)?
                .unwrap_or(scenarios::conventions::DiscardRule::AllExits),
            theta,
            horizon: parsed("horizon", horizon.map(|h| h.to_string()), common::parse_horizon)?,
            cells: parsed("cells", cells_text(&cells), common::parse_count_list)?,
            gridding,
            sweeps: parsed("sweeps", sweeps.map(|s| s.to_string()), common::parse_sweeps)?,
            memory_limit_gib: memory_gib(memory_limit_gib)?,
            refinement,
            json: true,
        };
        match &self.source {
            Source::Contract(f) => {
                // The synthesis of `controller="synth"` checks for signals after every
                // sweep (Ctrl-C stops it), without a progress bar.
                let mut obs = PyObserver::new(
                    py,
                    Some(false.into_pyobject(py)?.to_owned().into_any().unbind()),
                )?;
                let v = py.detach(|| {
                    surrogate::simulate::contract::results(&args, f, None, Some(&mut obs))
                });
                if let Some(e) = obs.finish(py) {
                    return Err(e);
                }
                return to_py(py, &v.map_err(py_err)?);
            }
            Source::Intersection(f) => {
                let sim = py
                    .detach(|| surrogate::simulate::intersection_results(&args, f.as_deref(), None))
                    .map_err(py_err)?;
                return to_py(py, &sim.json);
            }
            Source::Linear { .. } => {}
        }
        let (file, text) = linear_of(self, "simulate")?;
        let results = py
            .detach(|| surrogate::simulate::model_results(&args, Some((file, text))))
            .map_err(py_err)?;
        let v = if all { json!({ "results": results }) } else { results[0].clone() };
        to_py(py, &v)
    }

    /// The behavioural inclusion `S(N) ⊒ E` (Definition 3) of a contract file or the
    /// intersection: `holds`, with the `witness` η*, its `witness_enclosure`, the hidden box
    /// and the `proved` conditions when it holds, else the `counterexample` (the condition,
    /// the state of E, the observation and θ where it fails, and whether it is refuted for
    /// every member of N). A contract file gives its `check --json` `inclusion` object; the
    /// intersection the `bi_*` keys of `surrogate deltas --json` (`hidden`: `[βlo, βhi,
    /// Ψlo, Ψhi]`, the command line's `--hidden`).
    #[pyo3(signature = (*, hidden=None, reading=None))]
    fn inclusion(
        &self,
        py: Python<'_>,
        hidden: Option<Vec<f64>>,
        reading: Option<String>,
    ) -> PyResult<Py<PyAny>> {
        if let Source::Contract(f) = &self.source {
            contract_only_defaults("inclusion", hidden.is_some(), reading.is_some())?;
            let v = py
                .detach(|| -> anyhow::Result<Value> {
                    let verdict = f.case.check_inclusion()?;
                    Ok(surrogate::contract::inclusion_json(&f.case, &verdict))
                })
                .map_err(py_err)?;
            return to_py(py, &v);
        }
        let r = self.deltas_report(py, "inclusion", reading, None, Some(2), hidden)?;
        let v = json!({
            "holds": r["bi_holds"],
            "witness": r["bi_witness"],
            "witness_enclosure": r["bi_witness_enclosure"],
            "hidden": r["bi_hidden"],
            "proved": r["bi_proved"],
            "counterexample": r["bi_counterexample"],
            "unproved": r["bi_unproved"],
        });
        to_py(py, &v)
    }

    /// δ₁ (Proposition 1) per gridded input: a list of `{u, delta1}` (the intersection adds
    /// `xi_mean`, as `surrogate deltas --json` lists them).
    #[pyo3(signature = (*, reading=None))]
    fn delta1(&self, py: Python<'_>, reading: Option<String>) -> PyResult<Py<PyAny>> {
        if let Source::Contract(f) = &self.source {
            contract_only_defaults("delta1", false, reading.is_some())?;
            let rows = py.detach(|| f.case.delta1_per_input()).map_err(|e| py_err(e.into()))?;
            let v: Vec<Value> =
                rows.iter().map(|r| json!({ "u": r.u, "delta1": r.delta1 })).collect();
            return to_py(py, &json!(v));
        }
        let r = self.deltas_report(py, "delta1", reading, None, Some(2), None)?;
        to_py(py, &r["delta1_per_input"])
    }

    /// `surrogate deltas --json` of the intersection (the inclusion, δ₁, δ₂'s maximum and
    /// argmax, Theorem 1's contract; no CSV is written): `grid` points per axis of the δ₂
    /// grid (default 61), `delta2_norm` (`mahalanobis`, `euclidean`, `appendix`),
    /// `hidden` `[βlo, βhi, Ψlo, Ψhi]`.
    #[pyo3(signature = (*, reading=None, delta2_norm=None, grid=None, hidden=None))]
    fn deltas(
        &self,
        py: Python<'_>,
        reading: Option<String>,
        delta2_norm: Option<String>,
        grid: Option<i64>,
        hidden: Option<Vec<f64>>,
    ) -> PyResult<Py<PyAny>> {
        let r = self.deltas_report(py, "deltas", reading, delta2_norm, grid, hidden)?;
        to_py(py, &r)
    }

    /// Theorem 2's δ₂ at every proxy state of `states` (a NumPy array of shape `(..., n)`,
    /// `n` the proxy's dimension), under the input `u` (default 0 on every input axis, as
    /// the command line's δ₂ grid): a `float64` array of shape `(...)`.
    #[pyo3(signature = (states, *, u=None, delta2_norm=None, hidden=None, reading=None))]
    fn delta2<'py>(
        &self,
        py: Python<'py>,
        states: numpy::PyReadonlyArrayDyn<'py, f64>,
        u: Option<Vec<f64>>,
        delta2_norm: Option<String>,
        hidden: Option<Vec<f64>>,
        reading: Option<String>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let norm = parsed("delta2-norm", delta2_norm, surrogate::deltas::parse_norm)?
            .unwrap_or(relations::DeltaNorm::Mahalanobis);
        let (field, n, m) = match &self.source {
            Source::Contract(f) => {
                contract_only_defaults("delta2", hidden.is_some(), reading.is_some())?;
                let case = &f.case;
                let field =
                    py.detach(|| case.delta2_field(norm, None)).map_err(|e| py_err(e.into()))?;
                let m = case.agent.input_space().map_or(0, |b| b.dim());
                (field, case.proxy_state_space().dim(), m)
            }
            Source::Intersection(_) => {
                let case = self.intersection_case("delta2", reading)?;
                let hidden = hidden_text(&hidden)
                    .as_deref()
                    .map(surrogate::deltas::parse_hidden)
                    .transpose()
                    .map_err(py_err)?;
                let field = py
                    .detach(|| {
                        scenarios::intersection::deltas::delta2_field(&case, norm, hidden.as_ref())
                    })
                    .map_err(py_err)?;
                (field, 4, 1)
            }
            Source::Linear { .. } => return Err(no_surrogate("delta2")),
        };
        let u = u.unwrap_or_else(|| vec![0.0; m]);
        if u.len() != m {
            return Err(PyValueError::new_err(format!(
                "u: expected {m} input component(s), got {}",
                u.len()
            )));
        }
        if let Some((i, v)) = u.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(PyValueError::new_err(format!("u[{i}]: {v} is not a finite number")));
        }
        let shape = states.shape().to_vec();
        if shape.last() != Some(&n) {
            return Err(PyValueError::new_err(format!(
                "states: expected an array of shape (..., {n}) (the proxy's {n} axes), got {shape:?}"
            )));
        }
        let flat: Vec<f64> = states.as_array().iter().copied().collect();
        if let Some((i, v)) = flat.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "states: {v} at flat index {i} is not a finite number"
            )));
        }
        // The command line marks δ from a norm that is not a bound for this Σ as a comparison
        // only (`delta2_norm_sound: false`, `guarantee: false`); here a warning says so.
        if !norm.is_sound_for(field.cov()) {
            let text = format!(
                "delta2_norm={}: NOT A GUARANTEE: this norm does not bound δ₂ for the noise \
                 covariance (comparison only; the Mahalanobis norm is the sound one)",
                norm.as_str()
            );
            let text =
                std::ffi::CString::new(text).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
            PyErr::warn(py, &py.get_type::<pyo3::exceptions::PyUserWarning>(), &text, 1)?;
        }
        let values: Vec<f64> = py
            .detach(|| flat.chunks(n).map(|x| gmdp_core::DeltaField::at(&field, x, &u)).collect());
        let arr = ArrayD::from_shape_vec(IxDyn(&shape[..shape.len() - 1]), values)
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        Ok(PyArray::from_owned_array(py, arr).into_any())
    }

    /// The gridding relation's (ε, δ₃) (the coupling-compensator LMI, re-verified): the
    /// intersection's `surrogate delta3 --json` (`cells` default the paper's grid,
    /// `gridding` `exact`, `eps` 0.2, `route` `auto` or `norm-bound`, `reading`), or a
    /// contract file's relation on its grid (`cells`, `gridding`, `eps` default the
    /// file's; the keys of `delta3 --json`, `check --json` reports `delta3` and `r`).
    #[pyo3(signature = (*, cells=None, gridding=None, eps=None, route=None, reading=None))]
    fn delta3(
        &self,
        py: Python<'_>,
        cells: Option<Vec<i64>>,
        gridding: Option<String>,
        eps: Option<f64>,
        route: Option<String>,
        reading: Option<String>,
    ) -> PyResult<Py<PyAny>> {
        let cells = parsed("cells", cells_text(&cells), common::parse_count_list)?;
        let eps = parsed("eps", eps.map(float_text), common::parse_nonnegative)?;
        let v = match &self.source {
            Source::Contract(f) => {
                contract_only_defaults("delta3", false, reading.is_some())?;
                if route.is_some() {
                    return Err(PyValueError::new_err(
                        "route: applies to the intersection's `surrogate delta3`; a contract file's relation takes the default route",
                    ));
                }
                py.detach(|| -> anyhow::Result<Value> {
                    let surrogate::check::contract::ContractRelation {
                        counts,
                        gridding,
                        eps,
                        relation,
                    } = surrogate::check::contract::contract_relation(
                        f,
                        cells,
                        gridding.as_deref(),
                        eps,
                    )?;
                    let mut v = surrogate::delta3::relation_json(&relation?);
                    let o = v.as_object_mut().expect("object");
                    o.insert("scenario".into(), json!(f.name));
                    o.insert("cells".into(), json!(counts));
                    o.insert("eps".into(), json!(eps));
                    o.insert("gridding".into(), json!(gridding.name()));
                    Ok(v)
                })
                .map_err(py_err)?
            }
            Source::Intersection(Some(_)) => {
                return Err(PyValueError::new_err(
                    "delta3: `surrogate delta3` takes --scenario intersection (the built-in parameters); load(\"intersection\")",
                ));
            }
            Source::Intersection(None) => {
                let args = surrogate::delta3::Args {
                    scenario: "intersection".into(),
                    cells,
                    gridding: gridding.unwrap_or_else(|| "exact".into()),
                    reading: parsed("reading", reading, common::parse_reading)?
                        .unwrap_or(scenarios::conventions::NoiseReading::Variance),
                    eps: eps.unwrap_or(0.2),
                    route: route.unwrap_or_else(|| "auto".into()),
                    json: true,
                };
                py.detach(|| surrogate::delta3::compute_json(&args)).map_err(py_err)?
            }
            Source::Linear { .. } => return Err(no_surrogate("delta3")),
        };
        to_py(py, &v)
    }
}

impl Model {
    /// The intersection case of this model under `reading` (default the file's, else the
    /// variance reading).
    fn intersection_case(&self, what: &str, reading: Option<String>) -> PyResult<Intersection> {
        let Source::Intersection(f) = &self.source else {
            return Err(no_surrogate(what));
        };
        let reading = parsed("reading", reading, common::parse_reading)?
            .or(f.as_ref().map(|f| f.reading))
            .unwrap_or(scenarios::conventions::NoiseReading::Variance);
        Ok(match f {
            Some(f) => Intersection::new(f.params.clone(), reading),
            None => Intersection::builtin(reading),
        })
    }

    /// `surrogate deltas --json` (no CSV) on the intersection of this model.
    fn deltas_report(
        &self,
        py: Python<'_>,
        what: &str,
        reading: Option<String>,
        delta2_norm: Option<String>,
        grid: Option<i64>,
        hidden: Option<Vec<f64>>,
    ) -> PyResult<Value> {
        let case = self.intersection_case(what, reading)?;
        let args = surrogate::deltas::Args {
            scenario: self.scenario.clone().unwrap_or_else(|| self.name()),
            reading: case.reading(),
            delta2_norm: parsed("delta2-norm", delta2_norm, surrogate::deltas::parse_norm)?
                .unwrap_or(relations::DeltaNorm::Mahalanobis),
            json: true,
            csv: None,
            no_csv: true,
            grid: parsed("grid", grid.map(|g| g.to_string()), surrogate::deltas::parse_grid)?
                .unwrap_or(61),
            hidden: hidden_text(&hidden),
        };
        py.detach(|| -> anyhow::Result<Value> {
            let c = surrogate::deltas::compute_for(&case, &args)?;
            Ok(surrogate::deltas::report_json(&args, &c, None))
        })
        .map_err(py_err)
    }
}

/// A list of numbers as the command line's comma-separated text.
fn hidden_text(v: &Option<Vec<f64>>) -> Option<String> {
    v.as_ref().map(|v| v.iter().map(|x| float_text(*x)).collect::<Vec<_>>().join(","))
}

/// The refusal of an intersection-only option on a contract file.
fn contract_only_defaults(what: &str, hidden: bool, reading: bool) -> PyResult<()> {
    if hidden {
        return Err(PyValueError::new_err(format!(
            "{what}: hidden applies to the intersection (`surrogate deltas --hidden`); a contract file names its box H"
        )));
    }
    if reading {
        return Err(PyValueError::new_err(format!(
            "{what}: reading applies to the intersection case study; a contract file names its noise convention"
        )));
    }
    Ok(())
}

/// The refusal of a relation check on a linear model file.
fn no_surrogate(what: &str) -> PyErr {
    PyValueError::new_err(format!(
        "{what}: the relation checks of a surrogate need a contract file or the intersection; a linear model file's relation is in check() and synthesize().delta_parts"
    ))
}

/// The command line's `synth` arguments that `synthesize` and `synthesize_intersection`
/// share, from the keyword arguments (each value through the command line's parser).
fn synth_args(
    model: &Model,
    cells: Option<Vec<i64>>,
    gridding: Option<String>,
    eps: Option<f64>,
    delta: Option<String>,
    initial: Option<String>,
    refinement: Option<String>,
    label_reach: Option<String>,
    first_letter: Option<String>,
    sweeps: Option<i64>,
    threshold: Option<f64>,
    max_sweeps: Option<i64>,
    upper_bound: bool,
    memory_limit_gib: f64,
) -> PyResult<surrogate::synth::Args> {
    let mut args = surrogate::synth::Args::for_source(model.scenario.as_deref(), None);
    args.model = model.path.clone();
    args.cells = parsed("cells", cells_text(&cells), common::parse_count_list)?;
    args.gridding = gridding;
    args.eps = parsed("eps", eps.map(float_text), common::parse_nonnegative)?;
    args.delta = delta;
    args.initial = initial;
    args.refinement = refinement;
    args.label_reach = label_reach;
    args.first_letter = first_letter;
    args.sweeps = parsed("sweeps", sweeps.map(|s| s.to_string()), common::parse_sweeps)?;
    args.threshold = parsed("threshold", threshold.map(float_text), common::parse_nonnegative)?;
    args.max_sweeps =
        parsed("max-sweeps", max_sweeps.map(|s| s.to_string()), common::parse_sweeps)?;
    args.upper_bound = upper_bound;
    args.memory_limit_gib = memory_gib(memory_limit_gib)?;
    Ok(args)
}

/// `surrogate synth --model FILE` on a contract file: a [`Synthesis`] with the arrays over
/// the proxy's grid, the refined controller of `A × E` and its Monte Carlo.
fn synthesize_contract(
    py: Python<'_>,
    file: &ContractFile,
    args: &surrogate::synth::Args,
    mut obs: PyObserver,
) -> PyResult<Synthesis> {
    let outcome = py.detach(|| -> anyhow::Result<(Value, Parts, synth::Synthesis, CaseShared)> {
        let run = surrogate::synth::contract::run_chain_with(args, file, Some(&mut obs))?;
        let made = surrogate::simulate::contract::synthesised(file, &run)?;
        let abs = &run.prepared.abstraction;
        let parts = Parts {
            grid: abs.grid.clone(),
            dfa_initial: run.dfa.initial().index(),
            n_q: run.dfa.n_states(),
            inputs: abs.inputs.points().to_vec(),
        };
        let case = CaseShared {
            system: file.case.closed_loop()?,
            dfa: Arc::new(run.dfa.clone()),
            grid: abs.grid.clone(),
            policy: run.result.policy.clone(),
            inputs: parts.inputs.clone(),
            kind: CaseKind::Contract { file: Box::new(file.clone()), made },
        };
        Ok((run.summary, parts, run.result, case))
    });
    if let Some(e) = obs.finish(py) {
        return Err(e);
    }
    let (summary, parts, result, case) = outcome.map_err(py_err)?;
    let arrays = Arrays::new(py, &parts, &result.lower, result.upper.as_ref(), &result.policy)?;
    drop(result);
    Synthesis::new(py, summary, parts, arrays, None, Some(Arc::new(case)))
}

// ---------------------------------------------------------------------------------------
// Contract files and the intersection: the refined controller of `A × E`

/// What the synthesis of a contract file or the intersection keeps for its controller and
/// its Monte Carlo.
struct CaseShared {
    kind: CaseKind,
    /// The closed loop `A × E` (its outputs are what the controller's DFA reads).
    system: gmdp_core::Gmdp,
    dfa: Arc<synth::Dfa>,
    grid: abstraction::Grid,
    policy: synth::Policy,
    inputs: Vec<Vec<f64>>,
}

enum CaseKind {
    Contract {
        file: Box<ContractFile>,
        made: Synthesised,
    },
    Intersection {
        case: Box<Intersection>,
        file: Option<Box<IntersectionFile>>,
        controller: RefinedController,
    },
}

impl CaseShared {
    /// The intersection's run, its refined controller built as the command line builds it
    /// from the folder `--save` writes: the first cell under the run's initial rule, then
    /// the run's refinement (coupled with the relation's `Ā` when δ was computed).
    fn intersection(
        run: &surrogate::synth::IntersectionRun,
        file: Option<&IntersectionFile>,
    ) -> anyhow::Result<Self> {
        let s = &run.summary;
        let word = |key: &str, default: &'static str| -> String {
            s[key].as_str().unwrap_or(default).to_string()
        };
        let refinement = pipeline::soundness::parse_refinement(
            s["conventions"]["refinement"].as_str().unwrap_or("coupled"),
        )?;
        let gridding = common::parse_gridding(&word("gridding", "exact"))?;
        let choice = surrogate::synth::parse_initial(&word("initial", "best-in-eps"))?;
        let coupling = match refinement {
            RefinementKind::Coupled => run.prepared.coupling(gridding),
            RefinementKind::PerStep => None,
        };
        let abs = &run.prepared.abstraction;
        let inputs = abs.inputs.points().to_vec();
        let dfa = Arc::new(run.dfa.clone());
        let controller = scenarios::intersection::chain::controller(
            &run.case,
            dfa.clone(),
            Arc::new(run.result.policy.clone()),
            Arc::new(run.result.lower.clone()),
            Arc::new(abs.grid.clone()),
            run.prepared.ball.clone(),
            choice,
            inputs.clone(),
            coupling,
        )?;
        Ok(Self {
            system: run.case.closed_loop()?,
            dfa,
            grid: abs.grid.clone(),
            policy: run.result.policy.clone(),
            inputs,
            kind: CaseKind::Intersection {
                case: Box::new(run.case.clone()),
                file: file.map(|f| Box::new(f.clone())),
                controller,
            },
        })
    }

    fn controller(&self) -> &RefinedController {
        match &self.kind {
            CaseKind::Contract { made, .. } => &made.controller,
            CaseKind::Intersection { controller, .. } => controller,
        }
    }

    /// `trajectories` recorded episodes (streams 0, 1, …) from the concrete state `x0`.
    fn trajectories(
        &self,
        x0: &[f64],
        theta: &str,
        discard: scenarios::conventions::DiscardRule,
        seed: u64,
        horizon: usize,
        n: usize,
    ) -> anyhow::Result<Vec<gmdp_core::Trajectory>> {
        let controller = self.controller();
        let record = |monitor: &dyn Fn(u64) -> anyhow::Result<gmdp_core::Trajectory>| {
            (0..n as u64).map(monitor).collect::<anyhow::Result<Vec<_>>>()
        };
        match &self.kind {
            CaseKind::Intersection { case, .. } => {
                let params = surrogate::simulate::parse_theta(case, theta)?;
                let validity = case.validity_region(discard);
                let monitor = case.monitor();
                record(&|k| {
                    gmdp_core::sim::simulate_trajectory(
                        &self.system,
                        x0,
                        controller,
                        &monitor,
                        Some(&validity),
                        horizon,
                        &params,
                        seed,
                        k,
                    )
                    .map_err(|e| anyhow::anyhow!("trajectory {k}: {e}"))
                })
            }
            CaseKind::Contract { file, .. } => {
                let case = &file.case;
                let params = match theta {
                    "uniform" => match self.system.params() {
                        Some(b) => gmdp_core::ParamChoice::UniformPerRun(b.clone()),
                        None => gmdp_core::ParamChoice::Fixed(vec![]),
                    },
                    _ => gmdp_core::ParamChoice::Fixed(case.theta_nominal.clone()),
                };
                let validity = case.validity_region();
                let monitor = synth::DfaMonitor::new(
                    self.dfa.clone(),
                    sc::output_labelling(case, self.dfa.propositions()),
                );
                record(&|k| {
                    gmdp_core::sim::simulate_trajectory(
                        &self.system,
                        x0,
                        controller,
                        &monitor,
                        Some(&validity),
                        horizon,
                        &params,
                        seed,
                        k,
                    )
                    .map_err(|e| anyhow::anyhow!("trajectory {k}: {e}"))
                })
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// Synthesis results

/// The pieces of a linear-model run that a result keeps (all `Send`; the operator is
/// dropped).
struct Shared {
    file: ModelFile,
    settings: Settings,
    grid: abstraction::Grid,
    labels: abstraction::EpsLabelling,
    dfa: synth::Dfa,
    relation: Option<abstraction::GriddingRelation>,
    synthesis: synth::Synthesis,
    ball: synth::EpsBall,
    inputs: Vec<Vec<f64>>,
}

impl Shared {
    fn of(file: ModelFile, run: Run) -> Self {
        let Run { settings, abstraction, dfa, delta, synthesis, ball, .. } = run;
        let inputs = abstraction.inputs.points().to_vec();
        let pipeline::Abstraction { grid, labels, .. } = abstraction;
        Self {
            file,
            settings,
            grid,
            labels,
            dfa,
            relation: delta.relation,
            synthesis,
            ball,
            inputs,
        }
    }
}

/// What every result has: the grid, the automaton's size, the inputs.
struct Parts {
    grid: abstraction::Grid,
    dfa_initial: usize,
    n_q: usize,
    inputs: Vec<Vec<f64>>,
}

/// The NumPy arrays of a result (built once, read-only).
struct Arrays {
    lower: Py<PyAny>,
    upper: Option<Py<PyAny>>,
    policy: Py<PyAny>,
    inputs: Py<PyAny>,
}

/// One array per DFA state of a value field, stacked: shape `(n_dfa_states, *cells)`, the
/// grid's row-major cell order (the last axis fastest).
fn field_array<'py>(
    py: Python<'py>,
    values: &synth::ValueField,
    n_q: usize,
    counts: &[usize],
) -> PyResult<Bound<'py, PyAny>> {
    let n = values.n_cells();
    let mut flat = Vec::with_capacity(n_q * n);
    for q in 0..n_q {
        let q = DfaStateId::new(q);
        match values.array_f64(q) {
            Some(a) => flat.extend_from_slice(&a),
            None => flat.extend((0..n).map(|c| values.get(q, StateId::new(c)))),
        }
    }
    owned_array(py, &[&[n_q], counts].concat(), flat)
}

/// A vector as an array of `shape`, moved (not copied) into NumPy, made read-only.
fn owned_array<'py, T: numpy::Element>(
    py: Python<'py>,
    shape: &[usize],
    flat: Vec<T>,
) -> PyResult<Bound<'py, PyAny>> {
    let arr = ArrayD::from_shape_vec(IxDyn(shape), flat)
        .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    let a = PyArray::from_owned_array(py, arr).into_any();
    a.getattr("flags")?.setattr("writeable", false)?;
    Ok(a)
}

impl Arrays {
    fn new(
        py: Python<'_>,
        parts: &Parts,
        lower: &synth::ValueField,
        upper: Option<&synth::ValueField>,
        policy: &synth::Policy,
    ) -> PyResult<Self> {
        let counts = parts.grid.counts();
        let n_q = parts.n_q;
        let n = parts.grid.n_cells();
        let lower = field_array(py, lower, n_q, counts)?.unbind();
        let upper = match upper {
            Some(u) => Some(field_array(py, u, n_q, counts)?.unbind()),
            None => None,
        };
        let mut flat = Vec::with_capacity(n_q * n);
        for q in 0..n_q {
            let q = DfaStateId::new(q);
            flat.extend(
                (0..n).map(|c| policy.input(q, StateId::new(c)).map_or(-1, |u| u.index() as i64)),
            );
        }
        let policy = owned_array(py, &[&[n_q], counts].concat(), flat)?.unbind();
        let m = parts.inputs.first().map_or(0, Vec::len);
        let inputs = owned_array(py, &[parts.inputs.len(), m], parts.inputs.concat())?.unbind();
        Ok(Self { lower, upper, policy, inputs })
    }
}

/// The outcome of a synthesis: the command line's summary, the value and policy arrays, the
/// refined controller and the Monte Carlo (of `A × E` for a contract file or the
/// intersection).
#[pyclass(module = "surrogate_synthesis._surrogate", frozen)]
struct Synthesis {
    summary_json: Value,
    summary: Py<PyAny>,
    parts: Parts,
    arrays: Arrays,
    linear: Option<Arc<Shared>>,
    /// A contract file's or the intersection's controller and Monte Carlo.
    case: Option<Arc<CaseShared>>,
}

impl Synthesis {
    fn new(
        py: Python<'_>,
        summary_json: Value,
        parts: Parts,
        arrays: Arrays,
        linear: Option<Arc<Shared>>,
        case: Option<Arc<CaseShared>>,
    ) -> PyResult<Self> {
        let summary = to_py(py, &summary_json)?;
        Ok(Self { summary_json, summary, parts, arrays, linear, case })
    }

    fn linear(&self, what: &str) -> PyResult<&Arc<Shared>> {
        self.linear.as_ref().ok_or_else(|| {
            PyValueError::new_err(format!(
                "{what}: implemented for linear model files; a contract file's or the intersection's bounds at their initial states are in summary[\"initial_states\"]"
            ))
        })
    }

    fn key(&self, py: Python<'_>, key: &str) -> PyResult<Py<PyAny>> {
        to_py(py, &self.summary_json[key])
    }
}

/// The cell of the grid that contains `x` (`None` outside the grid).
fn cell_of(grid: &abstraction::Grid, x: &[f64]) -> PyResult<Option<StateId>> {
    if x.len() != grid.dim() {
        return Err(PyValueError::new_err(format!(
            "x: expected {} coordinates, got {}",
            grid.dim(),
            x.len()
        )));
    }
    let mut multi = Vec::with_capacity(x.len());
    for (a, &xa) in x.iter().enumerate() {
        match grid.axis_index_of(a, xa) {
            Some(k) => multi.push(k),
            None => return Ok(None),
        }
    }
    Ok(Some(grid.cell_id(&multi)))
}

/// The policy's input at the cell containing `x` in DFA state `q`.
fn policy_input(shared: &Shared, x: &[f64], q: usize) -> PyResult<Option<Vec<f64>>> {
    table_input(&shared.grid, &shared.synthesis.policy, &shared.inputs, shared.dfa.n_states(), x, q)
}

/// The input of `policy` at the cell of `grid` containing `x` in DFA state `q` (of `n`).
fn table_input(
    grid: &abstraction::Grid,
    policy: &synth::Policy,
    inputs: &[Vec<f64>],
    n: usize,
    x: &[f64],
    q: usize,
) -> PyResult<Option<Vec<f64>>> {
    if q >= n {
        return Err(PyValueError::new_err(format!(
            "q: DFA state {q} does not exist (the automaton has 0..{n})"
        )));
    }
    let Some(cell) = cell_of(grid, x)? else {
        return Ok(None);
    };
    Ok(policy.input(DfaStateId::new(q), cell).map(|u| inputs[u.index()].clone()))
}

#[pymethods]
impl Synthesis {
    /// The command line's `synth --json` object as a dict.
    #[getter]
    fn summary(&self, py: Python<'_>) -> Py<PyAny> {
        self.summary.clone_ref(py)
    }

    /// The lower bound per DFA state, `float64`, shape `(n_dfa_states, *cells)` (read-only).
    #[getter]
    fn lower(&self, py: Python<'_>) -> Py<PyAny> {
        self.arrays.lower.clone_ref(py)
    }

    /// The upper bound like `lower` (with `upper_bound=True`), else `None`.
    #[getter]
    fn upper(&self, py: Python<'_>) -> Option<Py<PyAny>> {
        self.arrays.upper.as_ref().map(|u| u.clone_ref(py))
    }

    /// The policy: index into `inputs` per DFA state and cell, `int64`, shape
    /// `(n_dfa_states, *cells)`, -1 where the state has no table.
    #[getter]
    fn policy(&self, py: Python<'_>) -> Py<PyAny> {
        self.arrays.policy.clone_ref(py)
    }

    /// The gridded inputs, `float64`, shape `(n_inputs, input_dim)`.
    #[getter]
    fn inputs(&self, py: Python<'_>) -> Py<PyAny> {
        self.arrays.inputs.clone_ref(py)
    }

    /// Cells per axis.
    #[getter]
    fn cells(&self) -> Vec<usize> {
        self.parts.grid.counts().to_vec()
    }

    /// The grid's cell centres on `axis`.
    fn centres(&self, axis: usize) -> PyResult<Vec<f64>> {
        let grid = &self.parts.grid;
        if axis >= grid.dim() {
            return Err(PyValueError::new_err(format!(
                "axis: {axis} does not exist (the grid has axes 0..{})",
                grid.dim()
            )));
        }
        Ok(grid.axis_centres(axis))
    }

    /// Number of DFA states.
    #[getter]
    fn n_dfa_states(&self) -> usize {
        self.parts.n_q
    }

    /// The DFA's initial state.
    #[getter]
    fn dfa_initial(&self) -> usize {
        self.parts.dfa_initial
    }

    /// δ: the number subtracted in every backup (model files) or the δ choice
    /// (`computed`, `none`, `const:X`: the intersection, whose range is `delta_range`).
    #[getter]
    fn delta(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        self.key(py, "delta")
    }

    /// The parts of δ: the gridding relation of a model file (`relation`), δ₁, δ₂, δ₃ of the
    /// intersection (`delta_parts`); `None` when δ was not computed.
    #[getter]
    fn delta_parts(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        match self.summary_json.get("delta_parts") {
            Some(_) => self.key(py, "delta_parts"),
            None => self.key(py, "relation"),
        }
    }

    /// Sweeps of the value iteration.
    #[getter]
    fn sweeps(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        self.key(py, "sweeps")
    }

    /// `converged`, `iteration-cap` or `sweep-count`.
    #[getter]
    fn stop_reason(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        self.key(py, "stop_reason")
    }

    /// The sup-norm change of the last sweep.
    #[getter]
    fn residual(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        self.key(py, "residual")
    }

    /// Whether the bounds are a guarantee (docs/soundness.md).
    #[getter]
    fn guarantee(&self) -> bool {
        self.summary_json["guarantee"].as_bool().unwrap_or(false)
    }

    /// The lower bound at every initial state (under the `initial` rule).
    #[getter]
    fn p_robust(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        self.key(py, "p_robust")
    }

    /// The first input at every initial state (`None`: no related cell, or decided).
    #[getter]
    fn first_input(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        self.key(py, "first_input")
    }

    /// The policy as a function: the input at the cell containing `x` in DFA state `q`
    /// (default: the initial state; `None` outside the grid or where `q` has no table).
    #[pyo3(signature = (x, q=None))]
    fn policy_at(&self, x: Vec<f64>, q: Option<usize>) -> PyResult<Option<Vec<f64>>> {
        let q = q.unwrap_or(self.parts.dfa_initial);
        if let Some(c) = &self.case {
            return table_input(&c.grid, &c.policy, &c.inputs, c.dfa.n_states(), &x, q);
        }
        let shared = self.linear("policy_at")?;
        policy_input(shared, &x, q)
    }

    /// The lower bound at a concrete state `x0` under `rule` (`containing` or
    /// `best-in-eps`; default: the run's), as the command line computes it for initial states.
    #[pyo3(signature = (x0, rule=None))]
    fn value_at(&self, x0: Vec<f64>, rule: Option<String>) -> PyResult<Option<f64>> {
        let shared = self.linear("value_at")?;
        let rule = match rule {
            Some(r) => surrogate::synth::parse_initial(&r).map_err(py_err)?,
            None => shared.settings.initial_cell,
        };
        if x0.len() != shared.grid.dim() {
            return Err(PyValueError::new_err(format!(
                "x0: expected {} coordinates, got {}",
                shared.grid.dim(),
                x0.len()
            )));
        }
        Ok(value_at_rule(shared, &x0, rule))
    }

    /// The refined controller of the run (coupled with the gridding relation when δ was
    /// computed and the refinement is `coupled`, else per-step).
    fn controller(&self) -> PyResult<RefinedControllerPy> {
        if let Some(case) = &self.case {
            let coupled = case.controller().refinement().is_proved();
            let m = case.inputs.first().map_or(0, Vec::len);
            return Ok(RefinedControllerPy {
                owner: Owner::Case(case.clone()),
                memory: None,
                m,
                coupled,
            });
        }
        let shared = self.linear("controller")?;
        let (c, coupled) = refined(shared).map_err(py_err)?;
        let m = shared.file.model.b.ncols();
        Ok(RefinedControllerPy {
            owner: Owner::Linear(shared.clone(), Box::new(c)),
            memory: None,
            m,
            coupled,
        })
    }

    /// The closed-loop Monte Carlo of this synthesis' refined controller (what `surrogate
    /// simulate --controller synth` does after its synthesis), plus `trajectories` recorded
    /// episodes (streams 0, 1, …: the first episodes of the Monte Carlo) as arrays.
    ///
    /// For a contract file: `simulate --model FILE --controller synth` (one entry per
    /// selected initial state in `initial_states`, default all), each with its
    /// trajectories; for the intersection: `simulate --scenario intersection --controller
    /// policy:DIR` on this synthesis' controller (`x0` an index or `vA,sA,vE,sE`, `theta`
    /// also `tA,tE`, `discard` the exits that discard a run).
    #[pyo3(signature = (*, x0=None, runs=None, seed=None, horizon=None, theta="nominal", trajectories=0, discard=None))]
    fn simulate(
        &self,
        py: Python<'_>,
        x0: Option<String>,
        runs: Option<i64>,
        seed: Option<u64>,
        horizon: Option<i64>,
        theta: &str,
        trajectories: usize,
        discard: Option<String>,
    ) -> PyResult<Py<PyAny>> {
        if let Some(case) = &self.case {
            return simulate_case(py, case, x0, runs, seed, horizon, theta, trajectories, discard);
        }
        let shared = self.linear("simulate")?.clone();
        let file = &shared.file;
        let runs = parsed("runs", runs.map(|r| r.to_string()), common::parse_positive_u64)?;
        let horizon = parsed("horizon", horizon.map(|h| h.to_string()), common::parse_horizon)?;
        let uniform = match theta {
            "nominal" => false,
            "uniform" if file.model.params.is_some() => true,
            "uniform" => {
                return Err(PyValueError::new_err(format!(
                    "--theta uniform: the model {} has no parameters",
                    file.origin
                )));
            }
            other => {
                return Err(PyValueError::new_err(format!(
                    "--theta: expected nominal or uniform for a model file, got '{other}'"
                )));
            }
        };
        let x0s = surrogate::simulate::parse_model_x0(file, x0.as_deref().unwrap_or("1"))
            .map_err(py_err)?;
        let config = gmdp_core::McConfig {
            runs: runs.unwrap_or(file.simulation.runs),
            seed: seed.unwrap_or(file.simulation.seed),
            horizon: horizon.unwrap_or(file.simulation.horizon),
            par: gmdp_core::Par::Rayon,
            params: linear::params_choice(file, uniform),
        };
        if trajectories as u64 > config.runs {
            return Err(PyValueError::new_err(format!(
                "trajectories: {trajectories} exceed the {} runs",
                config.runs
            )));
        }
        let shared = &shared;
        let work = || -> anyhow::Result<Vec<(Value, Vec<gmdp_core::Trajectory>)>> {
            let (controller, coupled) = refined(shared)?;
            let guarantee = shared.settings.guarantee() && coupled;
            let dfa = Arc::new(linear::automaton(file)?);
            let system = linear::concrete_system(file)?;
            let validity = linear::validity(file);
            let monitor = synth::DfaMonitor::new(dfa.clone(), linear::output_labelling(file));
            let mut out = Vec::new();
            for (name, x0) in &x0s {
                let summary = linear::monte_carlo(file, &controller, dfa.clone(), x0, &config)?;
                let mut v = surrogate::simulate::summary_json(&summary);
                let at = |rule| value_at_rule(shared, x0, rule);
                let obj = v.as_object_mut().expect("object");
                obj.insert("scenario".into(), json!(file.name));
                obj.insert("model_file".into(), json!(file.origin));
                obj.insert("x0".into(), json!(x0));
                obj.insert("x0_name".into(), json!(name));
                obj.insert("seed".into(), json!(config.seed));
                obj.insert("horizon".into(), json!(config.horizon));
                obj.insert("theta".into(), json!(theta));
                obj.insert("controller".into(), json!("synth"));
                let rule = shared.settings.initial_cell;
                obj.insert("p_robust".into(), json!(at(rule)));
                obj.insert(
                    "p_robust_by_initial".into(),
                    json!({
                        "containing": at(CellChoice::Containing),
                        "best-in-eps": at(CellChoice::BestInEps),
                    }),
                );
                obj.insert("initial".into(), json!(rule.as_str()));
                obj.insert("guarantee".into(), json!(guarantee));
                let mut trajs = Vec::with_capacity(trajectories);
                for k in 0..trajectories as u64 {
                    trajs.push(
                        gmdp_core::sim::simulate_trajectory(
                            &system,
                            x0,
                            &controller,
                            &monitor,
                            Some(&validity),
                            config.horizon,
                            &config.params,
                            config.seed,
                            k,
                        )
                        .map_err(|e| anyhow::anyhow!("trajectory {k}: {e}"))?,
                    );
                }
                out.push((v, trajs));
            }
            Ok(out)
        };
        let results = py.detach(work).map_err(py_err)?;
        let list = PyList::empty(py);
        for (v, trajs) in &results {
            let d = to_py(py, v)?;
            let d = d.bind(py);
            d.set_item("trajectories", trajectories_py(py, trajs)?)?;
            list.append(d)?;
        }
        if x0.as_deref() == Some("all") {
            let d = PyDict::new(py);
            d.set_item("results", list)?;
            Ok(d.into_any().unbind())
        } else {
            Ok(list.get_item(0)?.unbind())
        }
    }

    fn __repr__(&self) -> String {
        format!(
            "Synthesis(scenario={}, cells={:?}, sweeps={}, stop_reason={}, p_robust={})",
            self.summary_json["scenario"],
            self.cells(),
            self.summary_json["sweeps"],
            self.summary_json["stop_reason"],
            self.summary_json["p_robust"]
        )
    }
}

fn value_at_rule(shared: &Shared, x0: &[f64], rule: CellChoice) -> Option<f64> {
    linear::initial_value_at(
        &shared.file,
        &shared.settings,
        &shared.labels,
        &shared.grid,
        &shared.dfa,
        &shared.synthesis.lower,
        &shared.synthesis.policy,
        &shared.ball,
        rule,
        x0,
    )
    .map(|v| v.value)
}

/// Recorded episodes as a list of dicts: `states` and `outputs` (`(steps + 1, dim)`
/// arrays) and the `outcome`.
fn trajectories_py<'py>(
    py: Python<'py>,
    trajs: &[gmdp_core::Trajectory],
) -> PyResult<Bound<'py, PyList>> {
    let tl = PyList::empty(py);
    for t in trajs {
        let td = PyDict::new(py);
        td.set_item("states", rows_array(py, &t.states)?)?;
        td.set_item("outputs", rows_array(py, &t.outputs)?)?;
        td.set_item("outcome", outcome_name(&t.outcome))?;
        tl.append(td)?;
    }
    Ok(tl)
}

/// The Monte Carlo of a contract file's or the intersection's synthesis (the command line's
/// JSON), with `trajectories` recorded episodes per initial state.
fn simulate_case(
    py: Python<'_>,
    case: &CaseShared,
    x0: Option<String>,
    runs: Option<i64>,
    seed: Option<u64>,
    horizon: Option<i64>,
    theta: &str,
    trajectories: usize,
    discard: Option<String>,
) -> PyResult<Py<PyAny>> {
    let runs = parsed("runs", runs.map(|r| r.to_string()), common::parse_positive_u64)?;
    let discard_rule = parsed("discard", discard, common::parse_discard)?
        .unwrap_or(scenarios::conventions::DiscardRule::AllExits);
    let reading = match &case.kind {
        CaseKind::Intersection { case, .. } => Some(case.reading()),
        CaseKind::Contract { .. } => None,
    };
    let args = surrogate::simulate::Args {
        scenario: None,
        model: None,
        x0,
        controller: Some("synth".into()),
        runs,
        seed,
        reading,
        discard: discard_rule,
        theta: theta.to_string(),
        horizon: parsed("horizon", horizon.map(|h| h.to_string()), common::parse_horizon)?,
        cells: None,
        gridding: None,
        sweeps: None,
        memory_limit_gib: 8.0,
        refinement: None,
        json: true,
    };
    let work = || -> anyhow::Result<(Value, Vec<Vec<gmdp_core::Trajectory>>)> {
        let v = match &case.kind {
            CaseKind::Contract { file, made } => {
                surrogate::simulate::contract::results(&args, file, Some(made), None)?
            }
            CaseKind::Intersection { file, controller, .. } => {
                surrogate::simulate::intersection_results(&args, file.as_deref(), Some(controller))?
                    .json
            }
        };
        let runs = v["runs"].as_u64().unwrap_or(0);
        if trajectories as u64 > runs {
            return Err(common::bad_input(format!(
                "trajectories: {trajectories} exceed the {runs} runs"
            )));
        }
        let seed = v["seed"].as_u64().unwrap_or(0);
        let horizon = v["horizon"].as_u64().unwrap_or(0) as usize;
        let mut all = Vec::new();
        let starts: Vec<Vec<f64>> = match &case.kind {
            CaseKind::Contract { .. } => v["initial_states"]
                .as_array()
                .into_iter()
                .flatten()
                .map(|r| floats(&r["x0"]))
                .collect(),
            CaseKind::Intersection { case: ic, .. } => {
                let p = floats(&v["x0"]);
                vec![ic.initial_state([p[0], p[1], p[2], p[3]])]
            }
        };
        for x0 in &starts {
            all.push(case.trajectories(x0, theta, discard_rule, seed, horizon, trajectories)?);
        }
        Ok((v, all))
    };
    let (v, trajs) = py.detach(work).map_err(py_err)?;
    let d = to_py(py, &v)?;
    let b = d.bind(py);
    match &case.kind {
        CaseKind::Contract { .. } => {
            let rows = b.get_item("initial_states")?;
            for (i, t) in trajs.iter().enumerate() {
                rows.get_item(i)?.set_item("trajectories", trajectories_py(py, t)?)?;
            }
        }
        CaseKind::Intersection { .. } => {
            b.set_item("trajectories", trajectories_py(py, &trajs[0])?)?;
        }
    }
    Ok(d)
}

/// A JSON array of numbers as floats.
fn floats(v: &Value) -> Vec<f64> {
    v.as_array().into_iter().flatten().filter_map(Value::as_f64).collect()
}

fn outcome_name(o: &gmdp_core::sim::Outcome) -> &'static str {
    use gmdp_core::sim::Outcome;
    match o {
        Outcome::Satisfied { .. } => "satisfied",
        Outcome::Violated { .. } => "violated",
        Outcome::Discarded { .. } => "discarded",
        Outcome::HorizonReached => "horizon-reached",
    }
}

/// Rows of equal length as a `(len, dim)` `float64` array.
fn rows_array<'py>(py: Python<'py>, rows: &[Vec<f64>]) -> PyResult<Bound<'py, PyAny>> {
    let dim = rows.first().map_or(0, Vec::len);
    let arr = ArrayD::from_shape_vec(IxDyn(&[rows.len(), dim]), rows.concat())
        .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    Ok(PyArray::from_owned_array(py, arr).into_any())
}

/// The refined controller of a run, built as `surrogate simulate --controller synth` builds
/// it, and whether it is coupled.
fn refined(shared: &Shared) -> anyhow::Result<(RefinedController, bool)> {
    let file = &shared.file;
    let coupling = match (shared.settings.conventions.refinement, &shared.relation) {
        (RefinementKind::Coupled, Some(rel)) => {
            Some(linear::coupling_rule(file, &shared.settings, &shared.grid, rel)?)
        }
        _ => None,
    };
    let coupled = coupling.is_some();
    let c = linear::refined_controller(
        file,
        Arc::new(shared.grid.clone()),
        Arc::new(shared.dfa.clone()),
        Arc::new(shared.synthesis.lower.clone()),
        Arc::new(shared.synthesis.policy.clone()),
        shared.inputs.clone(),
        shared.ball.clone(),
        shared.settings.initial_cell,
        coupling,
    );
    Ok((c, coupled))
}

// ---------------------------------------------------------------------------------------
// The refined controller

/// The refined controller: `input(x, q)` reads the policy at the cell containing `x` in DFA
/// state `q`; `reset(x)` and `step(x)` run it as the closed loop does (memory: the DFA state
/// and the coupled abstract state).
#[pyclass(module = "surrogate_synthesis._surrogate", name = "Controller")]
struct RefinedControllerPy {
    owner: Owner,
    memory: Option<RefinedMemory>,
    m: usize,
    coupled: bool,
}

/// Whose controller it is: a linear model file's run (the controller built for it), or a
/// contract file's or the intersection's (kept by the run).
enum Owner {
    Linear(Arc<Shared>, Box<RefinedController>),
    Case(Arc<CaseShared>),
}

impl RefinedControllerPy {
    fn inner(&self) -> &RefinedController {
        match &self.owner {
            Owner::Linear(_, c) => c,
            Owner::Case(case) => case.controller(),
        }
    }

    /// The concrete state's dimension.
    fn state_dim(&self) -> usize {
        match &self.owner {
            Owner::Linear(shared, _) => shared.grid.dim(),
            Owner::Case(case) => case.system.state_dim(),
        }
    }

    /// The state `x` checked, and its output: `y` when given, else `x` (a linear model
    /// file) or `h(x)` of the closed loop `A × E`.
    fn state_output(&self, x: &[f64], y: Option<Vec<f64>>) -> PyResult<Vec<f64>> {
        let n = self.state_dim();
        if x.len() != n {
            return Err(PyValueError::new_err(format!(
                "x: expected {n} coordinates, got {}",
                x.len()
            )));
        }
        let expected = match &self.owner {
            Owner::Linear(..) => n,
            Owner::Case(case) => case.system.output().output_dim(),
        };
        if let Some(y) = y.as_ref().filter(|y| y.len() != expected) {
            return Err(PyValueError::new_err(format!(
                "y: expected {expected} output coordinates, got {}",
                y.len()
            )));
        }
        Ok(match (y, &self.owner) {
            (Some(y), _) => y,
            (None, Owner::Linear(..)) => x.to_vec(),
            (None, Owner::Case(case)) => {
                let mut y = vec![0.0; case.system.output().output_dim()];
                case.system.output_of(x, &mut y);
                y
            }
        })
    }
}

#[pymethods]
impl RefinedControllerPy {
    /// The policy's input at the cell containing `x` in DFA state `q` (`None` outside the
    /// grid or where `q` has no table).
    fn input(&self, x: Vec<f64>, q: usize) -> PyResult<Option<Vec<f64>>> {
        match &self.owner {
            Owner::Linear(shared, _) => policy_input(shared, &x, q),
            Owner::Case(c) => table_input(&c.grid, &c.policy, &c.inputs, c.dfa.n_states(), &x, q),
        }
    }

    /// Starts an episode at state `x` (output `y`, default `x` for a linear model file, the
    /// closed loop's output `h(x)` for a contract file or the intersection, whose `x` is the
    /// concrete state of `A × E`).
    #[pyo3(signature = (x, y=None))]
    fn reset(&mut self, x: Vec<f64>, y: Option<Vec<f64>>) -> PyResult<()> {
        let y = self.state_output(&x, y)?;
        self.memory = Some(self.inner().start(&x, &y));
        Ok(())
    }

    /// The input at state `x` (output `y`, default `x`) of the running episode; updates the
    /// controller's memory.
    #[pyo3(signature = (x, y=None))]
    fn step(&mut self, x: Vec<f64>, y: Option<Vec<f64>>) -> PyResult<Vec<f64>> {
        let y = self.state_output(&x, y)?;
        let mut memory = self
            .memory
            .take()
            .ok_or_else(|| PyValueError::new_err("step: call reset(x0) first"))?;
        let mut u = vec![0.0; self.m];
        self.inner().input(&mut memory, &x, &y, &mut u);
        self.memory = Some(memory);
        Ok(u)
    }

    /// Whether it follows the gridding relation's coupling (else it re-selects its cell at
    /// every step).
    #[getter]
    fn coupled(&self) -> bool {
        self.coupled
    }
}

// ---------------------------------------------------------------------------------------
// The module

/// The native module of `surrogate_synthesis`.
#[pymodule]
fn _surrogate(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(load, m)?)?;
    m.add_class::<Model>()?;
    m.add_class::<Synthesis>()?;
    m.add_class::<RefinedControllerPy>()?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
