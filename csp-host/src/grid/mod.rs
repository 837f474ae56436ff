//! `csp grid`: many runs as one object. A grid file (TOML) names envs, policies, seeds, a preset,
//! fixed `--set` overrides and swept axes; planning expands it into one run folder per
//! combination (each with the `config.toml` that `csp train` would write) and a manifest,
//! `grid.json`. The runs then go to the local cores ([`local`]) or to a Slurm job array
//! ([`slurm`]); either way each run is a `csp train --resume RUN`, which starts a run that has
//! only its `config.toml` and continues one that has a checkpoint. [`state`] reads what the run
//! folders (and Slurm) say, and [`report`] turns the finished runs into `csp compare`'s curves
//! and tables.
//!
//! The run folders are the truth: a run is finished when its `agent.bin` holds the last
//! iteration and its plots were written after it. The manifest lists the runs and the Slurm
//! submissions; a per-run `grid-run.json` records what the local runner saw (starts, finishes,
//! the last error).

pub mod local;
pub mod report;
pub mod slurm;
pub mod state;

use crate::config::RunConfig;
use crate::policies::PolicyKind;
use crate::train::{CONFIG_FILE, TrainError, TrainOptions, run_config};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The manifest's file name inside a grid folder.
pub const MANIFEST_FILE: &str = "grid.json";
/// The format version of [`Manifest`] this build reads and writes.
pub const GRID_FORMAT: u32 = 1;
/// The copy of the last planned grid file inside a grid folder.
pub const GRID_COPY_FILE: &str = "grid.toml";
/// The folder of the run folders inside a grid folder.
pub const RUNS_DIR: &str = "runs";

/// Errors of grid handling.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GridError {
    /// The grid file does not parse or names something invalid.
    #[error("grid file {path}: {why}")]
    GridFile {
        /// The grid file.
        path: PathBuf,
        /// What is wrong.
        why: String,
    },
    /// One run of the grid file has a bad configuration (unknown env, key, value, policy).
    #[error("grid file {path}: {source}")]
    RunConfig {
        /// The grid file.
        path: PathBuf,
        /// What `csp train` would have said.
        source: TrainError,
    },
    /// The output folder of a plan holds something other than a grid.
    #[error(
        "{0} is not a grid folder (it has no {MANIFEST_FILE} and is not empty); plan into a new or empty folder"
    )]
    NotGrid(PathBuf),
    /// A grid folder without a manifest.
    #[error("{0}: no grid manifest; make one with `csp grid plan GRID.toml --out DIR`")]
    NoManifest(PathBuf),
    /// A manifest of another format version.
    #[error(
        "{path}: grid manifest format {found}, this build reads format {GRID_FORMAT}; use the csp that planned it, or plan the grid again into a new folder"
    )]
    Format {
        /// The manifest.
        path: PathBuf,
        /// The version found.
        found: String,
    },
    /// A manifest that does not parse.
    #[error("{path}: not a grid manifest: {why}")]
    Manifest {
        /// The manifest.
        path: PathBuf,
        /// Why.
        why: String,
    },
    /// Re-planning would change a setting of a run that exists.
    #[error(
        "run {run}: the grid changes `{key}` from {old} to {new}; a planned run keeps its settings (plan the changed grid into another folder)"
    )]
    Changed {
        /// The run.
        run: String,
        /// The first key that differs.
        key: String,
        /// Its value in the run folder.
        old: String,
        /// Its value in the new grid.
        new: String,
    },
    /// A run folder of the manifest is gone.
    #[error(
        "run {run}: its folder {path} is missing (deleted by hand?); nothing was started: `csp grid plan GRID.toml --out DIR` plans it again"
    )]
    MissingRun {
        /// The run.
        run: String,
        /// Its folder.
        path: PathBuf,
    },
    /// Another `csp grid run` works on the folder.
    #[error("{0}: another `csp grid run` is working on this grid; wait for it or stop it")]
    Busy(PathBuf),
    /// `sbatch` is not installed.
    #[error(
        "sbatch not found: Slurm's commands are not on PATH; the job script {script} is written, submit it where Slurm runs (`sbatch {script}`)"
    )]
    NoSbatch {
        /// The job script.
        script: PathBuf,
    },
    /// A Slurm command failed.
    #[error("{command} failed: {why}")]
    Slurm {
        /// The command.
        command: String,
        /// Its message.
        why: String,
    },
    /// A child process could not be started.
    #[error("cannot start `{command}`: {source}")]
    Spawn {
        /// The command.
        command: String,
        /// The cause.
        source: std::io::Error,
    },
    /// File-system failure.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Nothing to report.
    #[error("{0}: no finished runs to report yet (`csp grid status` shows where the grid stands)")]
    NothingFinished(PathBuf),
    /// The compare machinery failed.
    #[error(transparent)]
    Compare(#[from] crate::compare::CompareError),
    /// An export of the report failed.
    #[error("run {run}: export: {source}")]
    Export {
        /// The run.
        run: String,
        /// The cause.
        source: crate::export::ExportError,
    },
    /// A cross-context matrix of the report failed.
    #[error("run {run}: cross: {source}")]
    Cross {
        /// The run.
        run: String,
        /// The cause.
        source: Box<crate::eval::CheckError>,
    },
    /// Writing an exported bank failed.
    #[error("run {run}: bank: {source}")]
    Bank {
        /// The run.
        run: String,
        /// The cause.
        source: crate::bank::BankError,
    },
}

/// An io error with its path.
pub(crate) fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> GridError + '_ {
    move |source| GridError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The seeds of a grid file: a count (`seeds = 3` is 0, 1, 2) or a list.
#[derive(Clone, Debug, Deserialize)]
#[serde(untagged)]
enum Seeds {
    Count(u64),
    List(Vec<u64>),
}

/// A grid file as written.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct GridFileToml {
    envs: Vec<String>,
    policies: Vec<String>,
    seeds: Seeds,
    #[serde(default = "default_preset")]
    preset: String,
    #[serde(default = "one")]
    threads: usize,
    #[serde(default)]
    set: toml::Table,
    #[serde(default)]
    axes: toml::Table,
}

fn default_preset() -> String {
    "quick".into()
}

fn one() -> usize {
    1
}

/// A parsed grid: what to expand.
#[derive(Clone, Debug, PartialEq)]
pub struct Grid {
    /// Env ids.
    pub envs: Vec<String>,
    /// Policy names.
    pub policies: Vec<String>,
    /// Seeds.
    pub seeds: Vec<u64>,
    /// Preset of every run.
    pub preset: String,
    /// Worker threads of every run (its `config.toml`'s `threads`).
    pub threads: usize,
    /// Overrides of every run, `SECTION.KEY=VALUE`, in key order.
    pub set: Vec<String>,
    /// Swept keys with their values (as `--set` writes them), in key order.
    pub axes: Vec<(String, Vec<String>)>,
}

/// A TOML value as `--set` writes it: numbers and booleans as themselves, a string bare, a list
/// of integers comma separated.
fn set_value(key: &str, v: &toml::Value) -> Result<String, String> {
    Ok(match v {
        toml::Value::Integer(i) => i.to_string(),
        toml::Value::Float(f) => f.to_string(),
        toml::Value::Boolean(b) => b.to_string(),
        toml::Value::String(s) => s.clone(),
        toml::Value::Array(items) => {
            let ints: Option<Vec<String>> = items
                .iter()
                .map(|i| i.as_integer().map(|i| i.to_string()))
                .collect();
            ints.ok_or_else(|| {
                format!("`{key}`: a list value must hold integers (a layer list such as [32, 32])")
            })?
            .join(",")
        }
        other => return Err(format!("`{key}`: {other} is not a value `--set` takes")),
    })
}

impl Grid {
    /// Parses the text of a grid file.
    pub fn parse(text: &str) -> Result<Self, String> {
        let g: GridFileToml = toml::from_str(text).map_err(|e| e.message().to_string())?;
        let seeds = match g.seeds {
            Seeds::Count(n) => (0..n).collect(),
            Seeds::List(v) => v,
        };
        let nonempty = |what: &str, n: usize| {
            if n == 0 {
                Err(format!("`{what}` is empty: a grid needs at least one"))
            } else {
                Ok(())
            }
        };
        nonempty("envs", g.envs.len())?;
        nonempty("policies", g.policies.len())?;
        nonempty("seeds", seeds.len())?;
        let twice = |what: &str, items: Vec<String>| -> Result<(), String> {
            let mut seen = BTreeSet::new();
            for i in items {
                if !seen.insert(i.clone()) {
                    return Err(format!("`{what}` names {i} twice"));
                }
            }
            Ok(())
        };
        twice("envs", g.envs.clone())?;
        twice("policies", g.policies.clone())?;
        twice("seeds", seeds.iter().map(|s| s.to_string()).collect())?;
        let mut set = Vec::new();
        for (k, v) in &g.set {
            set.push(format!("{k}={}", set_value(k, v)?));
        }
        let mut axes = Vec::new();
        for (k, v) in &g.axes {
            if g.set.contains_key(k) {
                return Err(format!(
                    "`{k}` is both in [set] and in [axes]; a key is fixed or swept, not both"
                ));
            }
            let values = v
                .as_array()
                .filter(|a| !a.is_empty())
                .ok_or_else(|| format!("axis `{k}`: expected a non-empty list of values"))?;
            let values: Vec<String> = values
                .iter()
                .map(|x| set_value(k, x))
                .collect::<Result<_, _>>()?;
            twice(&format!("axis {k}"), values.clone())?;
            axes.push((k.clone(), values));
        }
        Ok(Self {
            envs: g.envs,
            policies: g.policies,
            seeds,
            preset: g.preset,
            threads: g.threads,
            set,
            axes,
        })
    }

    /// Reads and parses a grid file.
    pub fn read(path: &Path) -> Result<Self, GridError> {
        let text = std::fs::read_to_string(path).map_err(io_err(path))?;
        Self::parse(&text).map_err(|why| GridError::GridFile {
            path: path.to_path_buf(),
            why,
        })
    }

    /// Every combination of the swept axes, each as `(key, value)` pairs in key order.
    fn settings(&self) -> Vec<Vec<(String, String)>> {
        let mut out: Vec<Vec<(String, String)>> = vec![Vec::new()];
        for (k, values) in &self.axes {
            out = out
                .into_iter()
                .flat_map(|prefix| {
                    values.iter().map(move |v| {
                        let mut p = prefix.clone();
                        p.push((k.clone(), v.clone()));
                        p
                    })
                })
                .collect();
        }
        out
    }

    /// Every run of the grid: env x policy x setting x seed, in that order.
    pub fn runs(&self) -> Vec<RunSpec> {
        let mut out = Vec::new();
        for env in &self.envs {
            for policy in &self.policies {
                for setting in self.settings() {
                    for &seed in &self.seeds {
                        let mut overrides = self.set.clone();
                        overrides.extend(setting.iter().map(|(k, v)| format!("{k}={v}")));
                        out.push(RunSpec {
                            name: run_name(env, policy, &setting, seed),
                            env: env.clone(),
                            policy: policy.clone(),
                            seed,
                            axes: setting.clone(),
                            preset: self.preset.clone(),
                            threads: self.threads,
                            overrides,
                        });
                    }
                }
            }
        }
        out
    }
}

/// The folder name of a run: `ENV__POLICY[__KEY=VALUE...]__sSEED`, with any character that does
/// not belong in a file name replaced by `_`.
pub fn run_name(env: &str, policy: &str, setting: &[(String, String)], seed: u64) -> String {
    let mut parts = vec![env.to_string(), policy.to_string()];
    parts.extend(setting.iter().map(|(k, v)| format!("{k}={v}")));
    parts.push(format!("s{seed}"));
    parts
        .iter()
        .map(|p| {
            p.chars()
                .map(|c| {
                    if c.is_ascii_alphanumeric() || "._=,+-".contains(c) {
                        c
                    } else {
                        '_'
                    }
                })
                .collect::<String>()
        })
        .collect::<Vec<_>>()
        .join("__")
}

/// One run of a grid.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RunSpec {
    /// Folder name under `runs/`.
    pub name: String,
    /// Env id.
    pub env: String,
    /// Policy name.
    pub policy: String,
    /// Seed.
    pub seed: u64,
    /// The swept axes' values of this run (its setting), in key order.
    pub axes: Vec<(String, String)>,
    /// Preset.
    pub preset: String,
    /// Worker threads.
    pub threads: usize,
    /// Every `--set` of the run: the fixed ones, then the axes.
    pub overrides: Vec<String>,
}

impl RunSpec {
    /// The configuration `csp train` would resolve for this run: the same validation (env,
    /// policy, preset, keys, ranges, the LQR oracle's envs).
    pub fn resolve(&self) -> Result<RunConfig, TrainError> {
        crate::envs::env_spec(&self.env)?;
        let cfg = run_config(&TrainOptions {
            env: self.env.clone(),
            policy: self.policy.clone(),
            preset: self.preset.clone(),
            seed: self.seed,
            overrides: self.overrides.clone(),
            out: PathBuf::new(),
            force: false,
            threads: self.threads,
        })?;
        cfg.validate()?;
        if cfg.policy == PolicyKind::Lqr && !crate::policies::lqr::LqrOracle::supports(&cfg.env) {
            return Err(TrainError::Unsupported {
                policy: cfg.policy.name().into(),
                env: cfg.env.clone(),
            });
        }
        Ok(cfg)
    }

    /// The group of the run: env, policy and setting (everything but the seed).
    pub fn group(&self) -> String {
        let mut g = format!("{} {}", self.env, self.policy);
        for (k, v) in &self.axes {
            g.push_str(&format!(" {k}={v}"));
        }
        g
    }

    /// The label of the run's group within its env: policy and setting.
    pub fn label(&self) -> String {
        let mut g = self.policy.clone();
        for (k, v) in &self.axes {
            g.push_str(&format!(" {k}={v}"));
        }
        g
    }
}

/// One submission of job arrays to Slurm.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SlurmSubmission {
    /// The job id `sbatch` gave.
    pub job_id: String,
    /// The job script, relative to the grid folder.
    pub script: String,
    /// The runs, by array index.
    pub runs: Vec<String>,
    /// Seconds since the Unix epoch at submission.
    pub submitted_unix: u64,
}

/// `grid.json`: the runs of a grid folder and its Slurm submissions.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// [`GRID_FORMAT`].
    pub format: u32,
    /// The version of csp that wrote it.
    pub csp_version: String,
    /// Every run ever planned into the folder, in plan order.
    pub runs: Vec<RunSpec>,
    /// Submissions to Slurm, oldest first.
    #[serde(default)]
    pub slurm: Vec<SlurmSubmission>,
}

/// A grid folder.
#[derive(Clone, Debug)]
pub struct GridDir {
    path: PathBuf,
}

impl GridDir {
    /// The grid folder at `path` (nothing is read yet).
    pub fn new(path: impl Into<PathBuf>) -> Self {
        Self { path: path.into() }
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The manifest's path.
    pub fn manifest_path(&self) -> PathBuf {
        self.path.join(MANIFEST_FILE)
    }

    /// The folder of run `name`.
    pub fn run_path(&self, name: &str) -> PathBuf {
        self.path.join(RUNS_DIR).join(name)
    }

    /// Reads the manifest; a missing one, one of another format version or one that does not
    /// parse is an error that says which.
    pub fn manifest(&self) -> Result<Manifest, GridError> {
        let path = self.manifest_path();
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(GridError::NoManifest(self.path.clone()));
            }
            Err(source) => return Err(GridError::Io { path, source }),
        };
        let bad = |why: String| GridError::Manifest {
            path: path.clone(),
            why,
        };
        let value: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
        match value.get("format") {
            Some(serde_json::Value::Number(n)) if n.as_u64() == Some(u64::from(GRID_FORMAT)) => {}
            Some(other) => {
                return Err(GridError::Format {
                    path,
                    found: other.to_string(),
                });
            }
            None => return Err(bad("no `format` field".into())),
        }
        serde_json::from_value(value).map_err(|e| bad(e.to_string()))
    }

    /// Writes the manifest atomically (only when it changed, so that planning twice leaves the
    /// folder as it was).
    pub fn write_manifest(&self, m: &Manifest) -> Result<(), GridError> {
        let path = self.manifest_path();
        let mut text = serde_json::to_string_pretty(m).expect("manifest serialises");
        text.push('\n');
        if std::fs::read_to_string(&path).ok().as_deref() == Some(text.as_str()) {
            return Ok(());
        }
        crate::io::write_atomic(&path, text.as_bytes()).map_err(io_err(&path))
    }

    /// The manifest, with every run folder checked to exist: a run folder deleted by hand is an
    /// error naming it, before anything starts.
    pub fn manifest_checked(&self) -> Result<Manifest, GridError> {
        let m = self.manifest()?;
        for r in &m.runs {
            let path = self.run_path(&r.name);
            if !path.join(CONFIG_FILE).is_file() {
                return Err(GridError::MissingRun {
                    run: r.name.clone(),
                    path,
                });
            }
        }
        Ok(m)
    }
}

/// What a plan did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct PlanSummary {
    /// Runs written now (new, or planned again after their folder was deleted).
    pub added: Vec<String>,
    /// Runs of the grid that existed with the same settings.
    pub kept: Vec<String>,
    /// Runs of the manifest that this grid file no longer names (kept, never deleted).
    pub not_in_grid: Vec<String>,
}

/// `section.key = value` of every setting of a `config.toml`, for finding what changed (the
/// override list itself is not a setting: the values it resolves to are).
fn flat_settings(cfg: &RunConfig) -> BTreeMap<String, String> {
    let table: toml::Table = toml::from_str(&cfg.to_toml()).expect("config.toml parses");
    let mut out = BTreeMap::new();
    for (k, v) in table {
        match v {
            toml::Value::Table(t) => {
                for (kk, vv) in t {
                    out.insert(format!("{k}.{kk}"), vv.to_string());
                }
            }
            _ if k == "overrides" => {}
            v => {
                out.insert(k, v.to_string());
            }
        }
    }
    out
}

/// The first setting that differs between two configurations: (key, old, new).
fn first_change(old: &RunConfig, new: &RunConfig) -> Option<(String, String, String)> {
    let (a, b) = (flat_settings(old), flat_settings(new));
    let keys: BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    keys.into_iter().find_map(|k| {
        let (x, y) = (a.get(k), b.get(k));
        (x != y).then(|| {
            let show = |v: Option<&String>| v.cloned().unwrap_or_else(|| "(absent)".into());
            (k.clone(), show(x), show(y))
        })
    })
}

/// Plans `grid_file` into `out`: validates every run as `csp train` would (nothing is written
/// when one is bad), then writes each new run's folder with its `config.toml`, a copy of the
/// grid file and the manifest. Planning again is a no-op; a grid extended with more seeds,
/// envs, policies or axis values adds their runs and keeps the others; a changed setting of a
/// run that exists is [`GridError::Changed`].
pub fn plan(grid_file: &Path, out: &Path) -> Result<PlanSummary, GridError> {
    let grid = Grid::read(grid_file)?;
    let runs = grid.runs();
    let mut resolved = Vec::with_capacity(runs.len());
    let mut names = BTreeSet::new();
    for r in &runs {
        let cfg = r.resolve().map_err(|source| GridError::RunConfig {
            path: grid_file.to_path_buf(),
            source,
        })?;
        if !names.insert(r.name.clone()) {
            return Err(GridError::GridFile {
                path: grid_file.to_path_buf(),
                why: format!("two runs share the folder name {}", r.name),
            });
        }
        resolved.push(cfg);
    }
    let dir = GridDir::new(out);
    let mut manifest = if dir.manifest_path().exists() {
        dir.manifest()?
    } else {
        if let Ok(mut entries) = std::fs::read_dir(out)
            && entries.next().is_some()
        {
            return Err(GridError::NotGrid(out.to_path_buf()));
        }
        Manifest {
            format: GRID_FORMAT,
            csp_version: env!("CARGO_PKG_VERSION").into(),
            runs: Vec::new(),
            slurm: Vec::new(),
        }
    };
    // Every check first, so that a refused plan writes nothing.
    let mut summary = PlanSummary::default();
    let mut to_write = Vec::new();
    for (r, cfg) in runs.iter().zip(&resolved) {
        let cfg_path = dir.run_path(&r.name).join(CONFIG_FILE);
        match std::fs::read_to_string(&cfg_path) {
            Ok(text) => {
                let old = RunConfig::from_toml(&text).map_err(|e| GridError::Manifest {
                    path: cfg_path.clone(),
                    why: e.to_string(),
                })?;
                if let Some((key, old, new)) = first_change(&old, cfg) {
                    return Err(GridError::Changed {
                        run: r.name.clone(),
                        key,
                        old,
                        new,
                    });
                }
                summary.kept.push(r.name.clone());
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                summary.added.push(r.name.clone());
                to_write.push((r, cfg));
            }
            Err(source) => {
                return Err(GridError::Io {
                    path: cfg_path,
                    source,
                });
            }
        }
    }
    for (r, cfg) in to_write {
        let p = dir.run_path(&r.name).join(CONFIG_FILE);
        crate::io::write_atomic(&p, cfg.to_toml().as_bytes()).map_err(io_err(&p))?;
    }
    let planned: BTreeSet<&str> = runs.iter().map(|r| r.name.as_str()).collect();
    summary.not_in_grid = manifest
        .runs
        .iter()
        .filter(|r| !planned.contains(r.name.as_str()))
        .map(|r| r.name.clone())
        .collect();
    for r in &runs {
        match manifest.runs.iter_mut().find(|m| m.name == r.name) {
            Some(m) => *m = r.clone(),
            None => manifest.runs.push(r.clone()),
        }
    }
    let copy = out.join(GRID_COPY_FILE);
    let text = std::fs::read(grid_file).map_err(io_err(grid_file))?;
    if std::fs::read(&copy).ok().as_deref() != Some(text.as_slice()) {
        crate::io::write_atomic(&copy, &text).map_err(io_err(&copy))?;
    }
    dir.write_manifest(&manifest)?;
    Ok(summary)
}

/// Seconds since the Unix epoch.
pub(crate) fn unix_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

#[cfg(test)]
mod tests {
    use super::*;

    const GRID: &str = r#"
envs = ["cartpole-fl-ood"]
policies = ["csp", "pearl"]
seeds = 2
[set]
"schedule.num_iterations" = 3
"sac.q_hidden" = [32, 32]
[axes]
"csp.spls" = [0.01, 0.05]
"#;

    /// The grid files of `examples/` are what the README and the results tell users to plan, so
    /// each must read and every run of it resolve, as `csp grid plan` checks before writing.
    #[test]
    fn every_example_grid_plans() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples");
        let mut files: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| {
                p.file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with("grid-"))
            })
            .collect();
        files.sort();
        assert!(files.len() >= 4, "examples/grid-*.toml: {files:?}");
        for f in files {
            let g = Grid::read(&f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
            let runs = g.runs();
            assert!(!runs.is_empty(), "{}", f.display());
            for r in runs {
                // A build without `mujoco` cannot resolve the MuJoCo envs; the test script runs
                // this test with the feature too.
                if crate::envs::unavailable_env_ids().contains(&r.env.as_str()) {
                    continue;
                }
                r.resolve()
                    .unwrap_or_else(|e| panic!("{}: {}: {e}", f.display(), r.name));
            }
        }
    }

    #[test]
    fn a_grid_expands_to_every_combination_with_its_overrides() {
        let g = Grid::parse(GRID).unwrap();
        assert_eq!(g.seeds, [0, 1]);
        assert_eq!(
            g.set,
            ["sac.q_hidden=32,32", "schedule.num_iterations=3"],
            "key order, lists as --set writes them"
        );
        let runs = g.runs();
        assert_eq!(runs.len(), 8);
        assert_eq!(runs[0].name, "cartpole-fl-ood__csp__csp.spls=0.01__s0");
        assert_eq!(runs[7].name, "cartpole-fl-ood__pearl__csp.spls=0.05__s1");
        assert_eq!(
            runs[3].overrides,
            [
                "sac.q_hidden=32,32",
                "schedule.num_iterations=3",
                "csp.spls=0.05"
            ]
        );
        assert_eq!(runs[3].group(), "cartpole-fl-ood csp csp.spls=0.05");
        let names: BTreeSet<_> = runs.iter().map(|r| &r.name).collect();
        assert_eq!(names.len(), 8, "every run has its own folder");
        for r in &runs {
            let cfg = r.resolve().unwrap();
            assert_eq!(cfg.train.schedule.num_iterations, 3);
            assert_eq!(cfg.threads, 1);
        }
    }

    #[test]
    fn bad_grid_files_are_refused_with_the_reason() {
        for (text, needle) in [
            (
                "envs = []\npolicies = [\"csp\"]\nseeds = 1",
                "`envs` is empty",
            ),
            (
                "envs = [\"a\"]\npolicies = [\"csp\"]\nseeds = [1, 1]",
                "twice",
            ),
            (
                "envs = [\"a\"]\npolicies = [\"csp\"]\nseeds = 1\nsed = 2",
                "unknown field `sed`",
            ),
            (
                "envs = [\"a\"]\npolicies = [\"csp\"]\nseeds = 1\n[axes]\n\"csp.spls\" = 0.1",
                "axis `csp.spls`",
            ),
            (
                "envs = [\"a\"]\npolicies = [\"csp\"]\nseeds = 1\n[set]\n\"csp.spls\" = 0.1\n[axes]\n\"csp.spls\" = [0.1]",
                "both in [set] and in [axes]",
            ),
        ] {
            let e = Grid::parse(text).unwrap_err();
            assert!(e.contains(needle), "{text}: {e}");
        }
    }

    #[test]
    fn a_changed_setting_is_named() {
        let g = Grid::parse(GRID).unwrap();
        let r = &g.runs()[0];
        let a = r.resolve().unwrap();
        let mut r2 = r.clone();
        r2.overrides.push("sac.reward_scale=3".into());
        let b = r2.resolve().unwrap();
        let (key, _, new) = first_change(&a, &b).unwrap();
        assert_eq!((key.as_str(), new.as_str()), ("sac.reward_scale", "3.0"));
        assert_eq!(first_change(&a, &a), None);
    }
}
