//! `csp grid run`: the runs of a grid on this machine's cores, N at a time, each a child
//! `csp train --resume RUN` pinned to its own core with `taskset`.
//!
//! - A child writes into its run's `train.log` and holds an exclusive lock on it for as long as
//!   it lives; a run whose log is locked is trained by another process (a child of a grid runner
//!   that was killed, or a Slurm task) and is waited for, never started twice.
//! - The children run in their own process group, so a Ctrl-C reaches the runner alone: it
//!   stops them (a killed `csp train` loses at most the iterations since its last checkpoint),
//!   records them as interrupted and returns; the next `csp grid run` resumes them.
//! - Only the runner writes a run's `grid-run.json`, and only while no child trains that run.

use super::state::{LOG_FILE, RunInfo, RunRecord, RunState, inspect, is_locked};
use super::{GridDir, GridError, Manifest, RunSpec, io_err, unix_now};
use std::collections::VecDeque;
use std::fs::{File, OpenOptions};
use std::io::Write as _;
use std::os::unix::process::{CommandExt as _, ExitStatusExt as _};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// The lock file of a grid folder that one `csp grid run` holds.
pub const RUNNER_LOCK: &str = "grid.lock";

/// How to run a grid locally.
#[derive(Clone, Debug)]
pub struct LocalOptions {
    /// Runs at a time.
    pub jobs: usize,
    /// The `csp` binary the children run.
    pub exe: PathBuf,
    /// The cores to pin the children to, one each, in order (empty: no pinning).
    pub cores: Vec<usize>,
    /// Start the runs whose last attempt failed again.
    pub retry_failed: bool,
    /// How often the children are polled.
    pub poll: Duration,
}

/// Something that happened, for the display.
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    /// A child started (it continues after iteration `from`, its last checkpoint).
    Started {
        /// The run.
        run: String,
        /// Its core, when pinned.
        core: Option<usize>,
        /// The iteration of its last checkpoint (0 for a fresh start).
        from: usize,
        /// Iterations of the run.
        total: usize,
    },
    /// A run finished.
    Finished {
        /// The run.
        run: String,
        /// Seconds this runner's attempt took (`None`: another process trained it).
        seconds: Option<f64>,
        /// Its last test return.
        test_return: Option<f64>,
    },
    /// A run failed.
    Failed {
        /// The run.
        run: String,
        /// The error.
        error: String,
    },
    /// Another process trains a run: it is waited for.
    Waiting {
        /// The run.
        run: String,
    },
    /// Nothing new; the counts may have moved.
    Tick,
}

/// The counts the display shows.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counts {
    /// Runs of the grid.
    pub runs: usize,
    /// Runs finished.
    pub done: usize,
    /// Runs being trained (by this runner or another process).
    pub running: usize,
    /// Runs that failed (this time, or before and not retried).
    pub failed: usize,
    /// Runs still to start.
    pub queued: usize,
    /// Iterations done of the runs this runner has to finish.
    pub iterations_done: usize,
    /// Iterations of the runs this runner has to finish.
    pub iterations_total: usize,
}

/// What a local run of the grid did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LocalSummary {
    /// Runs that were finished before.
    pub already_done: usize,
    /// Runs finished now.
    pub finished: Vec<String>,
    /// Failed runs with their errors.
    pub failed: Vec<(String, String)>,
    /// Runs stopped by the interruption (they resume from their checkpoints).
    pub interrupted: Vec<String>,
    /// Runs left to Slurm (queued or running there).
    pub on_slurm: Vec<String>,
    /// Whether the runner was stopped before the end.
    pub stopped: bool,
}

/// The cores this process may run on (`Cpus_allowed_list` of `/proc/self/status`), or
/// `0..available_parallelism` where that is not readable.
pub fn allowed_cores() -> Vec<usize> {
    let parsed = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            let list = s
                .lines()
                .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))?
                .trim()
                .to_string();
            parse_cpu_list(&list)
        });
    parsed.unwrap_or_else(|| {
        (0..std::thread::available_parallelism().map_or(1, |n| n.get())).collect()
    })
}

/// Parses a CPU list such as `0-3,8,10-11`.
pub fn parse_cpu_list(s: &str) -> Option<Vec<usize>> {
    let mut out = Vec::new();
    for part in s.split(',').filter(|p| !p.is_empty()) {
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b): (usize, usize) = (a.trim().parse().ok()?, b.trim().parse().ok()?);
                out.extend(a..=b);
            }
            None => out.push(part.trim().parse().ok()?),
        }
    }
    (!out.is_empty()).then_some(out)
}

/// Whether `taskset` (util-linux) can be run.
pub fn have_taskset() -> bool {
    Command::new("taskset")
        .arg("--version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// A child this runner started.
struct Running {
    spec: RunSpec,
    child: Child,
    core: Option<usize>,
    started: Instant,
    /// Length of the log before this attempt, so its error is read from its own lines.
    log_start: u64,
    total: usize,
}

/// A run another process trains.
struct Elsewhere {
    spec: RunSpec,
    core: Option<usize>,
    total: usize,
}

fn metrics_rows(dir: &Path) -> usize {
    std::fs::read_to_string(dir.join(crate::train::METRICS_FILE))
        .map(|t| t.lines().count().saturating_sub(1))
        .unwrap_or(0)
}

/// The last `error: ` line the log got after `from`, or how the process ended.
fn attempt_error(log: &Path, from: u64, status: std::process::ExitStatus) -> String {
    let text = std::fs::read(log).unwrap_or_default();
    let own = String::from_utf8_lossy(&text[(from as usize).min(text.len())..]).into_owned();
    if let Some(line) = own
        .lines()
        .rev()
        .find_map(|l| l.strip_prefix("error: ").map(str::to_string))
    {
        return line;
    }
    // No error of csp's own (a panic, an abort, a kill): the last line it wrote says most.
    let lines: Vec<&str> = own.lines().skip(1).collect();
    let last = lines
        .iter()
        .rev()
        .map(|l| l.trim())
        .find(|l| !l.is_empty())
        .map(|l| format!(": {l}"))
        .unwrap_or_default();
    let how = match (status.code(), status.signal()) {
        (Some(c), _) => format!("exited with code {c}"),
        (None, Some(9)) => "killed by signal 9 (out of memory, or killed by hand)".to_string(),
        (None, Some(s)) => format!("killed by signal {s}"),
        _ => "ended abnormally".to_string(),
    };
    format!("{how}{last} (log: {})", log.display())
}

/// Runs the unfinished runs of `grid` on this machine until every run is finished or failed,
/// or until `stop` is set (then the children are stopped and recorded as interrupted).
/// `on_event` sees every start, end and failure, and a tick at each poll.
pub fn run_local(
    grid: &GridDir,
    opts: &LocalOptions,
    stop: &AtomicBool,
    on_event: &mut dyn FnMut(&Event, &Counts),
) -> Result<LocalSummary, GridError> {
    let manifest = grid.manifest_checked()?;
    let lock_path = grid.path().join(RUNNER_LOCK);
    let lock = OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&lock_path)
        .map_err(io_err(&lock_path))?;
    match lock.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => {
            return Err(GridError::Busy(grid.path().to_path_buf()));
        }
        Err(std::fs::TryLockError::Error(e)) => return Err(io_err(&lock_path)(e)),
    }
    let mut runner = Runner::new(grid, &manifest, opts)?;
    runner.run(stop, on_event)?;
    drop(lock);
    Ok(runner.summary)
}

struct Runner<'a> {
    grid: &'a GridDir,
    opts: &'a LocalOptions,
    queue: VecDeque<(RunSpec, usize)>,
    running: Vec<Running>,
    elsewhere: Vec<Elsewhere>,
    counts: Counts,
    summary: LocalSummary,
    /// The runs this runner has to finish, with their iterations: (name, total, rows seen).
    mine: Vec<(String, usize, usize)>,
}

impl<'a> Runner<'a> {
    fn new(
        grid: &'a GridDir,
        manifest: &Manifest,
        opts: &'a LocalOptions,
    ) -> Result<Self, GridError> {
        let slurm = super::slurm::tasks(manifest);
        let mut r = Self {
            grid,
            opts,
            queue: VecDeque::new(),
            running: Vec::new(),
            elsewhere: Vec::new(),
            counts: Counts {
                runs: manifest.runs.len(),
                ..Counts::default()
            },
            summary: LocalSummary::default(),
            mine: Vec::new(),
        };
        for spec in &manifest.runs {
            let info: RunInfo = inspect(grid, spec, slurm.get(&spec.name))?;
            match &info.state {
                RunState::Done => {
                    r.summary.already_done += 1;
                    r.counts.done += 1;
                    // Finished by a child of a runner that was killed: settle its record.
                    let mut record = info.record.clone();
                    let dir = grid.run_path(&spec.name);
                    if record.starts > 0 && record.state != "done" && !is_locked(&dir) {
                        record.state = "done".into();
                        record.finishes += 1;
                        record.error = None;
                        record.updated_unix = unix_now();
                        record.write(&dir)?;
                    }
                }
                RunState::Running { where_ } if where_.starts_with("slurm") => {
                    r.summary.on_slurm.push(spec.name.clone());
                    r.counts.running += 1;
                }
                RunState::Queued { .. } => r.summary.on_slurm.push(spec.name.clone()),
                RunState::Running { .. } => {
                    r.mine.push((
                        spec.name.clone(),
                        info.iterations_total,
                        info.iterations_done,
                    ));
                    r.elsewhere.push(Elsewhere {
                        spec: spec.clone(),
                        core: info.record.core,
                        total: info.iterations_total,
                    });
                }
                RunState::Failed { error } if !opts.retry_failed => {
                    r.summary.failed.push((spec.name.clone(), error.clone()));
                    r.counts.failed += 1;
                }
                _ => {
                    r.mine.push((
                        spec.name.clone(),
                        info.iterations_total,
                        info.iterations_done,
                    ));
                    r.queue.push_back((spec.clone(), info.iterations_total));
                }
            }
        }
        Ok(r)
    }

    /// Sets iteration `rows` of run `name` (at most its total).
    fn set_rows(&mut self, name: &str, rows: usize) {
        if let Some(m) = self.mine.iter_mut().find(|m| m.0 == name) {
            m.2 = rows.min(m.1);
        }
    }

    /// Reads the progress of the runs being trained and updates the counts.
    fn refresh_counts(&mut self) {
        let live: Vec<String> = self
            .running
            .iter()
            .map(|c| c.spec.name.clone())
            .chain(self.elsewhere.iter().map(|e| e.spec.name.clone()))
            .collect();
        for name in live {
            let rows = metrics_rows(&self.grid.run_path(&name));
            self.set_rows(&name, rows);
        }
        self.counts.iterations_done = self.mine.iter().map(|m| m.2).sum();
        self.counts.iterations_total = self.mine.iter().map(|m| m.1).sum();
        self.counts.running = self.running.len() + self.elsewhere.len();
        self.counts.queued = self.queue.len();
    }

    /// A core no child (ours or another process's) is pinned to, else the least used one.
    fn free_core(&self) -> Option<usize> {
        let cores = &self.opts.cores;
        if cores.is_empty() {
            return None;
        }
        let used = |c: usize| {
            self.running.iter().filter(|r| r.core == Some(c)).count()
                + self.elsewhere.iter().filter(|e| e.core == Some(c)).count()
        };
        cores.iter().copied().min_by_key(|&c| used(c))
    }

    fn run(
        &mut self,
        stop: &AtomicBool,
        on_event: &mut dyn FnMut(&Event, &Counts),
    ) -> Result<(), GridError> {
        for e in &self.elsewhere {
            on_event(
                &Event::Waiting {
                    run: e.spec.name.clone(),
                },
                &self.counts,
            );
        }
        self.refresh_counts();
        let mut last_refresh = Instant::now() - Duration::from_secs(10);
        loop {
            if stop.load(Ordering::SeqCst) {
                self.stop_all()?;
                self.summary.stopped = true;
                return Ok(());
            }
            self.reap(on_event)?;
            self.check_elsewhere(on_event)?;
            while self.running.len() + self.elsewhere.len() < self.opts.jobs.max(1) {
                let Some((spec, total)) = self.queue.pop_front() else {
                    break;
                };
                self.start(spec, total, on_event)?;
            }
            if self.running.is_empty() && self.elsewhere.is_empty() && self.queue.is_empty() {
                self.refresh_counts();
                on_event(&Event::Tick, &self.counts);
                return Ok(());
            }
            if last_refresh.elapsed() >= Duration::from_millis(500) {
                self.refresh_counts();
                on_event(&Event::Tick, &self.counts);
                last_refresh = Instant::now();
            }
            std::thread::sleep(self.opts.poll);
        }
    }

    fn start(
        &mut self,
        spec: RunSpec,
        total: usize,
        on_event: &mut dyn FnMut(&Event, &Counts),
    ) -> Result<(), GridError> {
        let dir = self.grid.run_path(&spec.name);
        let log_path = dir.join(LOG_FILE);
        let mut log = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log_path)
            .map_err(io_err(&log_path))?;
        match log.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                // Started by another process since the runner looked.
                let core = RunRecord::read(&dir).core;
                on_event(
                    &Event::Waiting {
                        run: spec.name.clone(),
                    },
                    &self.counts,
                );
                self.elsewhere.push(Elsewhere { spec, core, total });
                return Ok(());
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(io_err(&log_path)(e)),
        }
        let core = self.free_core();
        // Where the run continues: its last checkpoint (agent.bin is saved with each one).
        let from = super::state::agent_iteration(&dir).unwrap_or(0).min(total);
        let mut record = RunRecord::read(&dir);
        record.state = "running".into();
        record.starts += 1;
        record.core = core;
        record.updated_unix = unix_now();
        record.write(&dir)?;
        let log_start = log.metadata().map_err(io_err(&log_path))?.len();
        writeln!(
            log,
            "== csp grid run: attempt {} on {}, from iteration {from}/{total}, core {}, unix time {}",
            record.starts,
            spec.name,
            core.map_or_else(|| "any".to_string(), |c| c.to_string()),
            record.updated_unix
        )
        .map_err(io_err(&log_path))?;
        let mut cmd = match core {
            Some(c) => {
                let mut t = Command::new("taskset");
                t.args(["-c", &c.to_string()]).arg(&self.opts.exe);
                t
            }
            None => Command::new(&self.opts.exe),
        };
        cmd.args(["train", "--quiet", "--resume"]).arg(&dir);
        let out = log.try_clone().map_err(io_err(&log_path))?;
        cmd.stdin(Stdio::null())
            .stdout(Stdio::from(out))
            .stderr(Stdio::from(log))
            .process_group(0);
        let child = cmd.spawn().map_err(|source| GridError::Spawn {
            command: format!("{cmd:?}"),
            source,
        })?;
        drop(cmd);
        on_event(
            &Event::Started {
                run: spec.name.clone(),
                core,
                from,
                total,
            },
            &self.counts,
        );
        self.running.push(Running {
            spec,
            child,
            core,
            started: Instant::now(),
            log_start,
            total,
        });
        Ok(())
    }

    /// Collects the children that ended.
    fn reap(&mut self, on_event: &mut dyn FnMut(&Event, &Counts)) -> Result<(), GridError> {
        let mut i = 0;
        while i < self.running.len() {
            let status = {
                let c = &mut self.running[i];
                let dir = self.grid.run_path(&c.spec.name);
                c.child.try_wait().map_err(io_err(&dir))?
            };
            let Some(status) = status else {
                i += 1;
                continue;
            };
            let c = self.running.swap_remove(i);
            self.ended(
                &c.spec,
                c.total,
                Some((status, c.log_start)),
                c.started,
                on_event,
            )?;
        }
        Ok(())
    }

    /// Records how a run's process ended (`status` is `None` for another process's).
    fn ended(
        &mut self,
        spec: &RunSpec,
        total: usize,
        status: Option<(std::process::ExitStatus, u64)>,
        started: Instant,
        on_event: &mut dyn FnMut(&Event, &Counts),
    ) -> Result<(), GridError> {
        let dir = self.grid.run_path(&spec.name);
        let info = inspect(self.grid, spec, None)?;
        let mut record = info.record.clone();
        record.updated_unix = unix_now();
        if info.state == RunState::Done {
            record.state = "done".into();
            record.finishes += 1;
            record.error = None;
            record.write(&dir)?;
            self.set_rows(&spec.name, total);
            self.counts.done += 1;
            self.summary.finished.push(spec.name.clone());
            on_event(
                &Event::Finished {
                    run: spec.name.clone(),
                    seconds: status.is_some().then(|| started.elapsed().as_secs_f64()),
                    test_return: info.last_return,
                },
                &self.counts,
            );
            return Ok(());
        }
        match status {
            Some((status, log_start)) => {
                let error = if status.success() {
                    format!(
                        "csp train ended without finishing the run ({} of {total} iterations)",
                        info.iterations_done
                    )
                } else {
                    attempt_error(&dir.join(LOG_FILE), log_start, status)
                };
                record.state = "failed".into();
                record.error = Some(error.clone());
                record.write(&dir)?;
                // A failed run's remaining iterations will not be trained: they leave the ETA.
                self.set_rows(&spec.name, total);
                self.counts.failed += 1;
                self.summary.failed.push((spec.name.clone(), error.clone()));
                on_event(
                    &Event::Failed {
                        run: spec.name.clone(),
                        error,
                    },
                    &self.counts,
                );
            }
            None => {
                // Another process's child ended without finishing (it was stopped, or it
                // failed and its error is in the log): the run goes back to the queue.
                record.state = "interrupted".into();
                record.write(&dir)?;
                self.queue.push_back((spec.clone(), total));
            }
        }
        Ok(())
    }

    /// Looks at the runs other processes train; those whose lock was released are settled.
    fn check_elsewhere(
        &mut self,
        on_event: &mut dyn FnMut(&Event, &Counts),
    ) -> Result<(), GridError> {
        let mut i = 0;
        while i < self.elsewhere.len() {
            if is_locked(&self.grid.run_path(&self.elsewhere[i].spec.name)) {
                i += 1;
                continue;
            }
            let e = self.elsewhere.swap_remove(i);
            self.ended(&e.spec, e.total, None, Instant::now(), on_event)?;
        }
        Ok(())
    }

    /// Stops every child and records its run as interrupted.
    fn stop_all(&mut self) -> Result<(), GridError> {
        for c in &mut self.running {
            // A kill of `csp train` is safe at any moment: every file is written atomically.
            let _ = c.child.kill();
        }
        for mut c in std::mem::take(&mut self.running) {
            let _ = c.child.wait();
            let dir = self.grid.run_path(&c.spec.name);
            let mut record = RunRecord::read(&dir);
            let info = inspect(self.grid, &c.spec, None)?;
            record.updated_unix = unix_now();
            if info.state == RunState::Done {
                record.state = "done".into();
                record.finishes += 1;
                self.summary.finished.push(c.spec.name.clone());
            } else {
                record.state = "interrupted".into();
                self.summary.interrupted.push(c.spec.name.clone());
            }
            record.write(&dir)?;
        }
        Ok(())
    }
}

/// Opens (creating) a run's log for appending, for tests and tools that train a run by hand.
pub fn open_log(run_dir: &Path) -> std::io::Result<File> {
    OpenOptions::new()
        .create(true)
        .append(true)
        .open(run_dir.join(LOG_FILE))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_lists_parse_as_the_kernel_writes_them() {
        assert_eq!(
            parse_cpu_list("0-3,8,10-11"),
            Some(vec![0, 1, 2, 3, 8, 10, 11])
        );
        assert_eq!(parse_cpu_list("5"), Some(vec![5]));
        assert_eq!(parse_cpu_list(""), None);
        assert_eq!(parse_cpu_list("0-x"), None);
        let cores = allowed_cores();
        assert!(!cores.is_empty(), "this process may run somewhere");
    }
}
