//! Where each run of a grid stands, read from its folder: its progress (`metrics.csv`), whether
//! it finished (`agent.bin` holds the last iteration and the plots were written after it),
//! whether a process is training it now (its `train.log` is locked), the local runner's record
//! (`grid-run.json`) and, for runs submitted to Slurm, what `squeue` and `sacct` say.

use super::{GridDir, GridError, RunSpec, io_err};
use crate::config::RunConfig;
use crate::policies::PolicyKind;
use crate::train::{AGENT_FILE, CHECKPOINT_FILE, CONFIG_FILE, METRICS_FILE};
use serde::{Deserialize, Serialize};
use std::io::Read as _;
use std::path::Path;

/// The log of a run's training processes, local and on Slurm. A process that trains the run
/// holds an exclusive lock on it, so a second one is never started on the same folder.
pub const LOG_FILE: &str = "train.log";
/// The local runner's record of a run.
pub const RECORD_FILE: &str = "grid-run.json";

/// What the local runner last saw of a run.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RunRecord {
    /// `running`, `done`, `failed` or `interrupted`.
    pub state: String,
    /// Processes started on the run.
    pub starts: u32,
    /// Times the run was seen to finish (a run finishes once).
    pub finishes: u32,
    /// The error of the last failed attempt.
    pub error: Option<String>,
    /// The core the last process was pinned to.
    pub core: Option<usize>,
    /// Seconds since the Unix epoch at the last change.
    pub updated_unix: u64,
}

impl RunRecord {
    /// The record of the run in `run_dir` (the default when there is none or it is unreadable).
    pub fn read(run_dir: &Path) -> Self {
        std::fs::read_to_string(run_dir.join(RECORD_FILE))
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or_default()
    }

    /// Writes the record atomically. Only while no process trains the run (a starting
    /// `csp train --resume` deletes the temporary files it finds in its folder).
    pub fn write(&self, run_dir: &Path) -> Result<(), GridError> {
        let path = run_dir.join(RECORD_FILE);
        let mut text = serde_json::to_string_pretty(self).expect("record serialises");
        text.push('\n');
        crate::io::write_atomic(&path, text.as_bytes()).map_err(io_err(&path))
    }
}

/// The state of a run.
#[derive(Clone, Debug, PartialEq)]
pub enum RunState {
    /// Every iteration is done and saved.
    Done,
    /// A process trains it now (`where_` says which, where known).
    Running {
        /// "local" or the Slurm job, where known.
        where_: String,
    },
    /// The last attempt failed.
    Failed {
        /// Its error.
        error: String,
    },
    /// Queued on Slurm.
    Queued {
        /// The Slurm job.
        job: String,
    },
    /// Started and stopped before the end: the next start resumes from its checkpoint.
    Interrupted,
    /// Never started.
    Pending,
}

impl RunState {
    /// One word for tables.
    pub fn word(&self) -> &'static str {
        match self {
            Self::Done => "done",
            Self::Running { .. } => "running",
            Self::Failed { .. } => "failed",
            Self::Queued { .. } => "queued",
            Self::Interrupted => "interrupted",
            Self::Pending => "pending",
        }
    }
}

/// What Slurm says of one array task.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SlurmTask {
    /// `JOB_INDEX`.
    pub job: String,
    /// Slurm's state word (`PENDING`, `RUNNING`, `COMPLETED`, `FAILED`, ...).
    pub state: String,
    /// Seconds since the Unix epoch at the submission.
    pub submitted_unix: u64,
}

/// A run's state and progress.
#[derive(Clone, Debug, PartialEq)]
pub struct RunInfo {
    /// The run's folder name.
    pub name: String,
    /// Its state.
    pub state: RunState,
    /// Iterations in `metrics.csv`.
    pub iterations_done: usize,
    /// Iterations of the whole run.
    pub iterations_total: usize,
    /// The best test return so far.
    pub best_return: Option<f64>,
    /// The last evaluated test return.
    pub last_return: Option<f64>,
    /// The local runner's record.
    pub record: RunRecord,
}

/// Iterations a run of `cfg` has (1 for the untrained LQR oracle: one evaluation).
pub fn total_iterations(cfg: &RunConfig) -> usize {
    if cfg.policy == PolicyKind::Lqr {
        1
    } else {
        cfg.train.schedule.num_iterations
    }
}

/// `(rows, best test return, last test return)` of a `metrics.csv`.
fn read_metrics(path: &Path) -> (usize, Option<f64>, Option<f64>) {
    let Ok(text) = std::fs::read_to_string(path) else {
        return (0, None, None);
    };
    let mut rows = 0;
    let (mut best, mut last) = (None::<f64>, None);
    for line in text.lines().skip(1) {
        rows += 1;
        if let Some(r) = line.split(',').nth(3).and_then(|v| v.parse::<f64>().ok()) {
            best = Some(best.map_or(r, |b| b.max(r)));
            last = Some(r);
        }
    }
    (rows, best, last)
}

/// The iteration `agent.bin` holds (written with every checkpoint, so the iteration a resumed
/// run continues from): the file starts with its format, its configuration and the iteration
/// count, so only that beginning is read.
pub fn agent_iteration(run_dir: &Path) -> Option<usize> {
    let f = std::fs::File::open(run_dir.join(AGENT_FILE)).ok()?;
    let mut head = Vec::new();
    f.take(1 << 20).read_to_end(&mut head).ok()?;
    let ((_, _, iteration), _) = postcard::take_from_bytes::<(u32, String, usize)>(&head).ok()?;
    Some(iteration)
}

/// Whether every iteration of the run is done and saved: the final `agent.bin` (written after
/// the final checkpoint) and the plots written after it.
pub fn is_finished(run_dir: &Path, total: usize) -> bool {
    if agent_iteration(run_dir) != Some(total) {
        return false;
    }
    let modified = |name: &str| std::fs::metadata(run_dir.join(name)).and_then(|m| m.modified());
    match (modified(AGENT_FILE), modified("curve.svg")) {
        (Ok(agent), Ok(curve)) => curve >= agent,
        _ => false,
    }
}

/// Whether a process holds the lock of the run's log (trains the run now).
pub fn is_locked(run_dir: &Path) -> bool {
    let Ok(f) = std::fs::File::open(run_dir.join(LOG_FILE)) else {
        return false;
    };
    matches!(f.try_lock(), Err(std::fs::TryLockError::WouldBlock))
}

/// The last `error: ...` line of the run's log, if any.
pub fn last_error(run_dir: &Path) -> Option<String> {
    let text = std::fs::read(run_dir.join(LOG_FILE)).ok()?;
    let tail = &text[text.len().saturating_sub(64 * 1024)..];
    String::from_utf8_lossy(tail)
        .lines()
        .rev()
        .find_map(|l| l.strip_prefix("error: ").map(str::to_string))
}

/// Where run `spec` of `grid` stands; `slurm` is what Slurm says of its latest submission.
pub fn inspect(
    grid: &GridDir,
    spec: &RunSpec,
    slurm: Option<&SlurmTask>,
) -> Result<RunInfo, GridError> {
    let dir = grid.run_path(&spec.name);
    let cfg_path = dir.join(CONFIG_FILE);
    let text = std::fs::read_to_string(&cfg_path).map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            GridError::MissingRun {
                run: spec.name.clone(),
                path: dir.clone(),
            }
        } else {
            GridError::Io {
                path: cfg_path.clone(),
                source: e,
            }
        }
    })?;
    let cfg = RunConfig::from_toml(&text).map_err(|e| GridError::Manifest {
        path: cfg_path.clone(),
        why: e.to_string(),
    })?;
    let total = total_iterations(&cfg);
    let (rows, best, last) = read_metrics(&dir.join(METRICS_FILE));
    let record = RunRecord::read(&dir);
    // The newer of the local record and the Slurm submission says how the last attempt ended.
    let slurm_newer = slurm.is_some_and(|s| s.submitted_unix >= record.updated_unix);
    let state = if is_finished(&dir, total) {
        RunState::Done
    } else if is_locked(&dir) {
        RunState::Running {
            where_: match slurm {
                Some(s) if slurm_newer && s.state == "RUNNING" => format!("slurm job {}", s.job),
                _ => "local".into(),
            },
        }
    } else if let Some(s) = slurm.filter(|_| slurm_newer) {
        match s.state.as_str() {
            "RUNNING" | "COMPLETING" => RunState::Running {
                where_: format!("slurm job {}", s.job),
            },
            "PENDING" | "CONFIGURING" | "REQUEUED" | "RESIZING" | "SUSPENDED" => {
                RunState::Queued { job: s.job.clone() }
            }
            // Completed but not finished: stopped early by its time limit or a resume that
            // ended at once; it resumes.
            "COMPLETED" => interrupted_or_pending(&dir, rows),
            other => RunState::Failed {
                error: format!(
                    "slurm job {} {other}{}",
                    s.job,
                    last_error(&dir)
                        .map(|e| format!(": {e}"))
                        .unwrap_or_default()
                ),
            },
        }
    } else if record.state == "failed" {
        RunState::Failed {
            error: record.error.clone().unwrap_or_else(|| "failed".into()),
        }
    } else {
        interrupted_or_pending(&dir, rows)
    };
    Ok(RunInfo {
        name: spec.name.clone(),
        state,
        iterations_done: rows.min(total),
        iterations_total: total,
        best_return: best,
        last_return: last,
        record,
    })
}

fn interrupted_or_pending(dir: &Path, rows: usize) -> RunState {
    if rows > 0 || dir.join(CHECKPOINT_FILE).exists() {
        RunState::Interrupted
    } else {
        RunState::Pending
    }
}

/// The runs of one group (env, policy and setting) by state.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GroupStatus {
    /// `ENV POLICY [KEY=VALUE...]`.
    pub group: String,
    /// Finished runs.
    pub done: usize,
    /// Runs being trained.
    pub running: usize,
    /// Failed runs.
    pub failed: usize,
    /// Runs not started, interrupted or queued on Slurm.
    pub pending: usize,
    /// The best test return of any run of the group so far.
    pub best_return: Option<f64>,
}

/// Where a whole grid stands.
#[derive(Clone, Debug, PartialEq)]
pub struct GridStatus {
    /// Every run with its state, in plan order.
    pub runs: Vec<(super::RunSpec, RunInfo)>,
    /// The groups, in plan order.
    pub groups: Vec<GroupStatus>,
    /// Slurm submissions of the grid.
    pub submissions: usize,
    /// Runs Slurm reported on (`squeue` or `sacct`).
    pub slurm_known: usize,
}

impl GridStatus {
    /// The totals over every group.
    pub fn totals(&self) -> GroupStatus {
        let mut t = GroupStatus {
            group: "all".into(),
            ..GroupStatus::default()
        };
        for g in &self.groups {
            t.done += g.done;
            t.running += g.running;
            t.failed += g.failed;
            t.pending += g.pending;
            t.best_return = match (t.best_return, g.best_return) {
                (Some(a), Some(b)) => Some(a.max(b)),
                (a, b) => a.or(b),
            };
        }
        t
    }
}

/// Reads every run folder of `grid` (and `squeue`/`sacct` for submitted runs).
pub fn status(grid: &GridDir) -> Result<GridStatus, GridError> {
    let manifest = grid.manifest_checked()?;
    let slurm = super::slurm::tasks(&manifest);
    let mut runs = Vec::new();
    let mut groups: Vec<GroupStatus> = Vec::new();
    for spec in &manifest.runs {
        let info = inspect(grid, spec, slurm.get(&spec.name))?;
        let name = spec.group();
        let g = match groups.iter().position(|g| g.group == name) {
            Some(i) => &mut groups[i],
            None => {
                groups.push(GroupStatus {
                    group: name,
                    ..GroupStatus::default()
                });
                groups.last_mut().expect("just pushed")
            }
        };
        match info.state {
            RunState::Done => g.done += 1,
            RunState::Running { .. } => g.running += 1,
            RunState::Failed { .. } => g.failed += 1,
            RunState::Queued { .. } | RunState::Interrupted | RunState::Pending => g.pending += 1,
        }
        if let Some(b) = info.best_return {
            g.best_return = Some(g.best_return.map_or(b, |x: f64| x.max(b)));
        }
        runs.push((spec.clone(), info));
    }
    Ok(GridStatus {
        runs,
        groups,
        submissions: manifest.slurm.len(),
        slurm_known: slurm.len(),
    })
}
