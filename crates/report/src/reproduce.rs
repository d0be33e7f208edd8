//! The reproduction's folder: runs [`scenarios::reproduce::compute`] and writes every file
//! into a new folder under the results root.

use std::path::{Path, PathBuf};

use anyhow::Context;
use pipeline::InputError;
use scenarios::Intersection;
use scenarios::conventions::NoiseReading;
use scenarios::reproduce::results::Results;
use scenarios::reproduce::{self as computation, Progress, ReadingArtefacts, StageClock};

use crate::figures;
use crate::manifest::{Manifest, git_commit, peak_rss_bytes, utc_now_rfc3339, utc_stamp};

/// Where a reproduction is written and what it computes.
#[derive(Clone, Debug)]
pub struct Options {
    /// The folder that holds one sub-folder per run (`results/`).
    pub results_root: PathBuf,
    /// Name of this run's folder (default: a UTC timestamp).
    pub name: Option<String>,
    /// Overwrite an existing folder of the same name.
    pub force: bool,
    /// The command line, for the manifest.
    pub command: Vec<String>,
    /// What to compute.
    pub computation: computation::Options,
}

/// The output folder of a run; refuses to reuse one without `force`.
///
/// # Errors
/// An [`InputError`] for a name that is not a plain folder name or names an existing folder
/// (without `force`); an I/O error when the folder cannot be made.
pub fn prepare_output(root: &Path, name: Option<&str>, force: bool) -> anyhow::Result<PathBuf> {
    let name = name.map(str::to_string).unwrap_or_else(utc_stamp);
    if name.is_empty() || name.contains('/') || name == "." || name == ".." {
        return Err(
            InputError::setting("--name", format!("'{name}' is not a plain folder name")).into()
        );
    }
    let dir = root.join(&name);
    if dir.exists() {
        if !force {
            return Err(InputError::Invalid(format!(
                "{} exists: pass --force to overwrite it or choose another --name",
                dir.display()
            ))
            .into());
        }
        std::fs::remove_dir_all(&dir).with_context(|| format!("removing {}", dir.display()))?;
    }
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    Ok(dir)
}

fn artefacts_names(artefacts: &[(NoiseReading, ReadingArtefacts)]) -> Vec<(NoiseReading, usize)> {
    artefacts.iter().map(|(r, a)| (*r, a.figures.len())).collect()
}

/// Runs the reproduction and writes `results.json`, `report.md`, the figures and
/// `manifest.json` into a new folder under `opts.results_root`; returns the folder and the
/// results.
///
/// # Errors
/// When the folder cannot be prepared, a step of the chain fails or a file cannot be written.
pub fn run(opts: &Options, progress: &dyn Progress) -> anyhow::Result<(PathBuf, Results)> {
    let started = utc_now_rfc3339();
    let dir = prepare_output(&opts.results_root, opts.name.as_deref(), opts.force)?;
    let mut clock = StageClock::default();
    let reproduction = computation::compute(&opts.computation, &mut clock, progress)?;
    let (results, artefacts) = (reproduction.results, reproduction.readings);
    let case = Intersection::builtin(NoiseReading::Variance);
    clock.time("figures", || -> anyhow::Result<()> {
        for (reading, a) in &artefacts {
            for (k, slice) in a.figures.iter().enumerate() {
                figures::render_slice(
                    slice,
                    &case,
                    &dir.join(format!("fig5_{}_x0_{}", reading.json_key(), k + 1)),
                    *reading,
                )?;
            }
            figures::render_delta2(
                &a.delta2,
                &dir.join(format!("fig4_delta2_{}", reading.json_key())),
                *reading,
            )?;
        }
        Ok(())
    })?;
    let json = serde_json::to_string_pretty(&results)?;
    std::fs::write(dir.join("results.json"), json + "\n")?;
    std::fs::write(
        dir.join("report.md"),
        figures::report_markdown(&results, &artefacts_names(&artefacts)),
    )?;
    let manifest = Manifest {
        commit: git_commit(),
        rustc: crate::manifest::RUSTC_VERSION.into(),
        command: opts.command.clone(),
        seeds: [
            ("monte_carlo".to_string(), opts.computation.seed),
            ("inclusion_search".to_string(), 0),
        ]
        .into_iter()
        .collect(),
        threads: rayon::current_num_threads(),
        wall_s: clock.stages().to_vec(),
        wall_total_s: clock.total(),
        peak_rss_bytes: peak_rss_bytes(),
        started_utc: started,
    };
    std::fs::write(dir.join("manifest.json"), serde_json::to_string_pretty(&manifest)? + "\n")?;
    Ok((dir, results))
}
