//! Export of finite abstractions to Storm's explicit DRN format, and a reader for round trips.
//!
//! The exported MDP has one state per cell plus an explicit absorbing state `outside`
//! (index `n_cells`) that receives the mass leaving the grid, so every row is a probability
//! distribution as Storm requires. Action `u` of a cell is input `u`. Labels are atomic
//! propositions: `init` on the given cells, `outside` on the sink, and for each proposition
//! `p` of a labelling: `p` where every possible letter contains `p`, `p_possible` where some
//! but not all do (at ε = 0 every cell has one letter, so only `p` appears).
//!
//! The header carries the metadata as `//` comments (ignored by Storm): the grid box, the
//! counts, the numbering `index = row-major, last axis fastest`, the centre formula and the
//! input points, so that a state index can be mapped back to coordinates
//! ([`DrnModel::metadata`], [`grid_metadata`]).
//!
//! The library writes to a caller-supplied `&mut impl Write` and does no file I/O itself.

use std::io::Write;

use gmdp_core::{FiniteMdp, InputId, Labelling, StateId};

use crate::error::{AbstractionError, Result};
use crate::grid::{Grid, InputGrid};

/// Metadata lines describing a grid abstraction (written as `// key: value` comments).
pub fn grid_metadata(grid: &Grid, inputs: &InputGrid, gridding: &str) -> Vec<String> {
    let mut m = Vec::new();
    m.push(format!("gridding: {gridding}"));
    m.push(format!("dim: {}", grid.dim()));
    for a in 0..grid.dim() {
        let (lo, hi) = grid.domain().interval(a);
        m.push(format!(
            "axis {a}: lower {lo:e} upper {hi:e} cells {} width {:e}",
            grid.counts()[a],
            grid.widths()[a]
        ));
    }
    m.push("index: row-major over the axes, last axis fastest".into());
    m.push("centre: lower_a + (i_a + 0.5) * width_a".into());
    for (u, p) in inputs.points().iter().enumerate() {
        let s: Vec<String> = p.iter().map(|v| format!("{v:e}")).collect();
        m.push(format!("input {u}: [{}]", s.join(", ")));
    }
    m.push(format!("outside: state {} (absorbing, mass leaving the grid)", grid.n_cells()));
    m
}

/// Per-state label names from a labelling (see the module docs).
pub fn labels_of(labelling: &dyn Labelling, state: StateId) -> Vec<String> {
    let set = &labelling.letter_sets()[labelling.letter_set_of(state) as usize];
    let mut out = Vec::new();
    for (p, name) in labelling.propositions().iter().enumerate() {
        let bit = 1u32 << p;
        let n_with = set.iter().filter(|l| *l & bit != 0).count();
        if n_with == set.len() {
            out.push(name.clone());
        } else if n_with > 0 {
            out.push(format!("{name}_possible"));
        }
    }
    out
}

fn check_label(name: &str) -> Result<()> {
    let ok = name.chars().next().is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
        && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
    if ok {
        Ok(())
    } else {
        Err(AbstractionError::Invalid {
            field: "label",
            reason: format!("'{name}' is not an identifier"),
        })
    }
}

fn io(e: std::io::Error) -> AbstractionError {
    AbstractionError::Io(e.into())
}

/// Writes `mdp` as a DRN MDP with an explicit `outside` sink.
///
/// `labels(s)` lists the label names of cell `s` (identifiers); `init` lists the initial
/// cells; `metadata` lines become header comments. Probabilities are written in the shortest
/// form that reads back to the same f64.
pub fn write_drn(
    out: &mut impl Write,
    mdp: &FiniteMdp,
    labels: &dyn Fn(StateId) -> Vec<String>,
    init: &[StateId],
    metadata: &[String],
) -> Result<()> {
    use gmdp_core::BellmanOperator;
    let n = mdp.n_states();
    let n_u = mdp.n_inputs();
    let mut is_init = vec![false; n];
    for s in init {
        if s.index() >= n {
            return Err(AbstractionError::Invalid {
                field: "init",
                reason: format!("state {s} ≥ {n}"),
            });
        }
        is_init[s.index()] = true;
    }
    writeln!(out, "// Exported by the abstraction crate (contract-based surrogate synthesis)")
        .map_err(io)?;
    for line in metadata {
        writeln!(out, "// {line}").map_err(io)?;
    }
    writeln!(
        out,
        "@type: MDP\n@parameters\n\n@reward_models\n\n@nr_states\n{}\n@nr_choices\n{}\n@model",
        n + 1,
        n * n_u + 1
    )
    .map_err(io)?;
    for s in 0..n {
        let mut names = Vec::new();
        if is_init[s] {
            names.push("init".to_string());
        }
        for l in labels(StateId::new(s)) {
            check_label(&l)?;
            if l == "init" || l == "outside" {
                return Err(AbstractionError::Invalid {
                    field: "label",
                    reason: format!("'{l}' is reserved"),
                });
            }
            names.push(l);
        }
        if names.is_empty() {
            writeln!(out, "state {s}").map_err(io)?;
        } else {
            writeln!(out, "state {s} {}", names.join(" ")).map_err(io)?;
        }
        for u in 0..n_u {
            writeln!(out, "\taction {u}").map_err(io)?;
            let (cols, probs) = mdp.row(StateId::new(s), InputId::new(u));
            let mut mass = 0.0;
            for (c, p) in cols.iter().zip(probs) {
                writeln!(out, "\t\t{c} : {p:e}").map_err(io)?;
                mass += p;
            }
            let lost = 1.0 - mass;
            if lost > 0.0 {
                writeln!(out, "\t\t{n} : {lost:e}").map_err(io)?;
            }
        }
    }
    writeln!(out, "state {n} outside\n\taction 0\n\t\t{n} : 1").map_err(io)?;
    Ok(())
}

/// A DRN model as read back.
#[derive(Clone, Debug, PartialEq)]
pub struct DrnModel {
    /// `@type`.
    pub model_type: String,
    /// The header comments (without `// `).
    pub metadata: Vec<String>,
    /// Labels per state.
    pub labels: Vec<Vec<String>>,
    /// `choices[s][a]` = successors and probabilities of action `a` of state `s`.
    pub choices: Vec<Vec<Vec<(usize, f64)>>>,
}

impl DrnModel {
    /// The first state labelled `label`, if any.
    pub fn state_with_label(&self, label: &str) -> Option<usize> {
        self.labels.iter().position(|l| l.iter().any(|x| x == label))
    }

    /// The states labelled `label`.
    pub fn states_with_label(&self, label: &str) -> Vec<usize> {
        (0..self.labels.len()).filter(|&s| self.labels[s].iter().any(|x| x == label)).collect()
    }

    /// Drops the `outside` sink: the sub-probability MDP over the other states (which must be
    /// numbered before it, as [`write_drn`] does).
    pub fn to_finite_mdp(&self) -> Result<FiniteMdp> {
        let sink = self.state_with_label("outside");
        let n = sink.unwrap_or(self.labels.len());
        let n_u = self.choices.iter().take(n).map(|c| c.len()).max().unwrap_or(1);
        FiniteMdp::from_rows(n, n_u, |s, u| {
            self.choices[s.index()]
                .get(u.index())
                .map(|row| {
                    row.iter()
                        .filter(|(t, _)| Some(*t) != sink)
                        .map(|&(t, p)| (StateId::new(t), p))
                        .collect()
                })
                .unwrap_or_default()
        })
        .map_err(AbstractionError::from)
    }
}

/// Parses DRN text (the subset [`write_drn`] writes, which is also what Storm exports for MDPs
/// without rewards).
pub fn read_drn(text: &str) -> Result<DrnModel> {
    let err = |line: usize, reason: String| AbstractionError::Drn { line, reason };
    let mut model_type = String::new();
    let mut metadata = Vec::new();
    let mut n_states: Option<usize> = None;
    let mut labels: Vec<Vec<String>> = Vec::new();
    let mut choices: Vec<Vec<Vec<(usize, f64)>>> = Vec::new();
    let mut lines = text.lines().enumerate().peekable();
    let mut in_model = false;
    while let Some((i, raw)) = lines.next() {
        let ln = i + 1;
        let line = raw.trim();
        if let Some(c) = line.strip_prefix("//") {
            if !in_model {
                metadata.push(c.trim_start().to_string());
            }
            continue;
        }
        if line.is_empty() {
            continue;
        }
        if !in_model {
            if let Some(t) = line.strip_prefix("@type:") {
                model_type = t.trim().to_string();
            } else if line == "@nr_states" {
                let (_, v) = lines.next().ok_or_else(|| err(ln, "missing state count".into()))?;
                n_states = Some(
                    v.trim().parse().map_err(|_| err(ln + 1, format!("bad state count '{v}'")))?,
                );
            } else if line == "@model" {
                in_model = true;
                let n = n_states.ok_or_else(|| err(ln, "@model before @nr_states".into()))?;
                labels = vec![Vec::new(); n];
                choices = vec![Vec::new(); n];
            }
            continue;
        }
        let mut parts = line.split_whitespace();
        match parts.next() {
            Some("state") => {
                let s: usize = parts
                    .next()
                    .and_then(|v| v.parse().ok())
                    .ok_or_else(|| err(ln, format!("bad state line '{line}'")))?;
                if s >= labels.len() {
                    return Err(err(ln, format!("state {s} ≥ @nr_states {}", labels.len())));
                }
                labels[s] = parts.filter(|p| !p.starts_with('[')).map(str::to_string).collect();
                // Actions follow.
                while let Some((j, next)) = lines.peek() {
                    let t = next.trim();
                    if !t.starts_with("action") {
                        break;
                    }
                    let _ = j;
                    lines.next();
                    let mut row = Vec::new();
                    while let Some((k, tr)) = lines.peek() {
                        let tt = tr.trim();
                        if tt.starts_with("action") || tt.starts_with("state") || tt.is_empty() {
                            break;
                        }
                        let kl = k + 1;
                        let (to, p) = tt
                            .split_once(':')
                            .ok_or_else(|| err(kl, format!("bad transition '{tt}'")))?;
                        let to: usize =
                            to.trim().parse().map_err(|_| err(kl, format!("bad target '{to}'")))?;
                        let p: f64 = p
                            .trim()
                            .parse()
                            .map_err(|_| err(kl, format!("bad probability '{p}'")))?;
                        if to >= labels.len() || !(0.0..=1.0).contains(&p) {
                            return Err(err(kl, format!("transition {to} : {p} out of range")));
                        }
                        row.push((to, p));
                        lines.next();
                    }
                    choices[s].push(row);
                }
            }
            _ => return Err(err(ln, format!("unexpected line '{line}'"))),
        }
    }
    if !in_model {
        return Err(err(text.lines().count(), "no @model section".into()));
    }
    Ok(DrnModel { model_type, metadata, labels, choices })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernel::GriddingMode;
    use crate::labels::{EpsLabelling, LabelFaces, LabelNorm};
    use crate::memory::MemoryLimit;
    use crate::model::{AxisDynamics, FactoredModel};
    use crate::sparse::build_sparse;
    use gmdp_core::AxisBox;

    /// Issue 4: the DRN export round-trips through our own reader.
    #[test]
    fn drn_round_trips() {
        let grid =
            Grid::new(AxisBox::new(vec![-1.0, 0.0], vec![1.0, 2.0]).unwrap(), vec![4, 3]).unwrap();
        let inputs = InputGrid::from_points(1, vec![vec![-0.5], vec![0.5]]).unwrap();
        let axes = vec![
            AxisDynamics {
                self_coeff: 0.9,
                parent: None,
                input_coeffs: vec![0.7],
                offset: 0.0,
                std_dev: 0.4,
            },
            AxisDynamics {
                self_coeff: 1.0,
                parent: Some((0, 0.5)),
                input_coeffs: vec![0.0],
                offset: 0.1,
                std_dev: 0.3,
            },
        ];
        let model = FactoredModel::new(grid.clone(), inputs.clone(), axes).unwrap();
        let mdp = build_sparse(&model, GriddingMode::Exact, 1e-9, MemoryLimit::UNLIMITED).unwrap();
        let labelling = EpsLabelling::new(
            &grid,
            vec![0, 1],
            vec![("target".into(), AxisBox::new(vec![0.0, 1.0], vec![1.0, 2.0]).unwrap())],
            0.1,
            LabelNorm::Inf,
            LabelFaces::All,
        )
        .unwrap();
        let mut buf = Vec::new();
        let meta = grid_metadata(&grid, &inputs, "exact");
        write_drn(&mut buf, &mdp, &|s| labels_of(&labelling, s), &[StateId::new(5)], &meta)
            .unwrap();
        let text = String::from_utf8(buf).unwrap();
        let back = read_drn(&text).unwrap();
        assert_eq!(back.model_type, "MDP");
        assert_eq!(back.metadata[1..], meta[..]);
        assert_eq!(back.labels.len(), grid.n_cells() + 1);
        assert_eq!(back.states_with_label("init"), vec![5]);
        assert_eq!(back.state_with_label("outside"), Some(grid.n_cells()));
        for s in 0..grid.n_cells() {
            assert_eq!(
                back.labels[s].iter().filter(|l| *l != "init").cloned().collect::<Vec<_>>(),
                labels_of(&labelling, StateId::new(s))
            );
            for row in &back.choices[s] {
                let total: f64 = row.iter().map(|e| e.1).sum();
                assert!((total - 1.0).abs() < 1e-12, "rows are distributions with the sink");
            }
        }
        // The sub-probability MDP comes back bit for bit.
        assert_eq!(back.to_finite_mdp().unwrap(), mdp);
        assert!(read_drn("@type: MDP\n@model\n").is_err());
        assert!(matches!(
            read_drn("@nr_states\n1\n@model\nstate 0\n\taction 0\n\t\t3 : 1\n"),
            Err(AbstractionError::Drn { line: 6, .. })
        ));
    }
}
