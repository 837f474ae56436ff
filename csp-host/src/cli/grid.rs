//! `csp grid`: plan a grid of runs, run it on the local cores or on Slurm, watch it, report it.

use super::CliResult;
use crate::export::MaskChoice;
use crate::grid::local::{Counts, Event, LocalOptions, allowed_cores, have_taskset, run_local};
use crate::grid::report::{ExportOptions, ReportOptions, report};
use crate::grid::slurm::{SlurmOptions, submit, write_job};
use crate::grid::state::{RunState, status};
use crate::grid::{GridDir, plan};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

const GRID_HELP: &str = "\
A grid file names what to cross; every combination is one run folder:

  # grid.toml
  envs = [\"cartpole-fl-ood\"]
  policies = [\"csp\", \"pearl\"]
  seeds = 3                      # seeds 0, 1, 2 (or a list: [0, 5, 9])
  preset = \"quick\"               # default quick
  threads = 1                    # worker threads of each run (default 1: one core per run)
  [set]                          # --set of every run
  \"sac.reward_scale\" = 5
  [axes]                         # swept: one run per value (and per combination of axes)
  \"csp.spls\" = [0.01, 0.05]

Typical session:
  csp grid plan grid.toml --out runs/study       # 12 run folders + runs/study/grid.json
  csp grid run runs/study --jobs 2               # both cores; Ctrl-C stops, run again continues
  csp grid status runs/study                     # done, running, failed, pending per group
  csp grid report runs/study --reference LQR=200 # curves and tables into runs/study/report/
  csp grid slurm runs/study --partition cpu --time 04:00:00 --submit   # or on a cluster

Each run is an ordinary run folder (runs/study/runs/ENV__POLICY[__KEY=VALUE]__sSEED) that
`csp train --resume`, `csp eval`, `csp export` and `csp compare` take as they are.";

/// Subcommands of `csp grid`.
#[derive(Subcommand)]
#[command(after_help = GRID_HELP)]
pub enum GridCommand {
    /// Expand a grid file into run folders (each with its config.toml) and a manifest.
    Plan(PlanArgs),
    /// Run the grid's unfinished runs on this machine, N at a time, one core each.
    Run(RunArgs),
    /// Write (and with --submit, submit) a Slurm job array of the grid's unfinished runs.
    Slurm(SlurmArgs),
    /// Print where the grid stands: done, running, failed and pending runs, best return so far.
    Status(StatusArgs),
    /// Compare the finished runs per env (curves with bands, tables, selected paths, exported
    /// banks) into GRID/report/.
    Report(ReportArgs),
}

/// Arguments of `csp grid plan`.
#[derive(Args)]
#[command(after_help = "\
Examples:
  csp grid plan examples/grid-smoke.toml --out runs/smoke
  csp grid plan grid.toml --out runs/study       # again after adding seeds: adds their runs

Every run is validated as `csp train` validates it (env, policy, preset, keys, ranges) before
anything is written. Planning again is a no-op; a grid extended with more envs, policies, seeds
or axis values adds the new runs and keeps the others, finished or not; a change to a setting of
a run that exists is refused and names the run and the key. The manifest is DIR/grid.json (with
its format version), and DIR/grid.toml is a copy of the last grid file planned.")]
pub struct PlanArgs {
    /// The grid file (TOML; `csp grid --help` shows one).
    grid: PathBuf,
    /// The grid folder.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

/// Arguments of `csp grid run`.
#[derive(Args)]
#[command(after_help = "\
Examples:
  csp grid run runs/study                 # as many runs at a time as this process has cores
  csp grid run runs/study --jobs 2
  csp grid run runs/study --jobs 1 --skip-failed

Each run is a child `csp train --resume RUN` pinned to a core of its own (taskset), so a run
never started starts and an interrupted one continues from its checkpoint; finished runs are
skipped. A child's output goes to RUN/train.log, which it keeps locked while it lives: a run
another process trains (a child of a runner that was killed, a Slurm task) is waited for, never
started twice. Ctrl-C (SIGINT) or SIGTERM stops the children and records them as interrupted;
the next `csp grid run` resumes them. A failed run is recorded with its error in
RUN/grid-run.json (and `csp grid status` shows it); the next run starts it again unless
--skip-failed. The display shows runs done, running and failed, the iterations and the ETA.
Each child is pinned to one core: for a grid whose runs have `threads` > 1, use --no-pin (or
fewer jobs than cores and --no-pin).")]
pub struct RunArgs {
    /// The grid folder (made by `csp grid plan`).
    dir: PathBuf,
    /// Runs at a time (default: the cores this process may use).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..=1024))]
    jobs: Option<u64>,
    /// Leave the runs whose last attempt failed alone.
    #[arg(long)]
    skip_failed: bool,
    /// Do not pin the runs to cores.
    #[arg(long)]
    no_pin: bool,
    /// No progress bar (the lines of starts, ends and failures are still printed).
    #[arg(long)]
    quiet: bool,
}

/// Arguments of `csp grid slurm`.
#[derive(Args)]
#[command(after_help = "\
Examples:
  csp grid slurm runs/study                                  # write the job script only
  csp grid slurm runs/study --partition cpu --time 04:00:00 --submit
  csp grid slurm runs/study --cpus-per-task 2 --mem 4G --max-parallel 20 --submit

The script (DIR/slurm/job-K.sbatch) has one array task per run that is not finished, running
or queued; each task runs `csp train --resume RUN` (a run never started starts from its
config.toml, an interrupted one continues from its checkpoint) with its output appended to
RUN/train.log, under the lock `csp grid run` uses. Slurm's own messages go to
DIR/slurm/job-K-JOB_TASK.out. The script calls this csp binary by its absolute path; set CSP_BIN
in the job's environment to use another. A run's worker threads are the grid file's `threads`:
match --cpus-per-task to it. With --submit the script goes to sbatch and the job id into
DIR/grid.json, so that `csp grid status` can ask squeue and sacct about it.")]
pub struct SlurmArgs {
    /// The grid folder (made by `csp grid plan`).
    dir: PathBuf,
    /// `#SBATCH --partition`.
    #[arg(long, value_name = "P")]
    partition: Option<String>,
    /// `#SBATCH --time`, e.g. `04:00:00` or `2-00` (default: the partition's limit).
    #[arg(long, value_name = "T")]
    time: Option<String>,
    /// `#SBATCH --cpus-per-task`.
    #[arg(long, value_name = "C", default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=4096))]
    cpus_per_task: u64,
    /// `#SBATCH --mem`, e.g. `4G` (default: the partition's).
    #[arg(long, value_name = "M")]
    mem: Option<String>,
    /// At most this many array tasks at once (`--array=0-N%M`).
    #[arg(long, value_name = "M", value_parser = clap::value_parser!(u64).range(1..))]
    max_parallel: Option<u64>,
    /// `#SBATCH --job-name`.
    #[arg(long, value_name = "NAME", default_value = "csp-grid")]
    job_name: String,
    /// Submit the script with sbatch and record the job id in the manifest.
    #[arg(long)]
    submit: bool,
}

/// Arguments of `csp grid status`.
#[derive(Args)]
#[command(after_help = "\
Examples:
  csp grid status runs/study
  csp grid status runs/study --runs       # also one line per run
  csp grid status runs/study --json

The run folders are the truth: a run is done when its final agent and plots are written,
running while a process holds its train.log, failed when its last attempt failed (the error is
shown), pending otherwise (never started, interrupted, or queued on Slurm). For submitted runs
squeue and sacct are asked where they are on PATH. `best return` is the best test return of
any run of the group so far. JSON: {\"runs\": [{\"name\", \"group\", \"state\", \"where\",
\"iterations_done\", \"iterations_total\", \"best_return\", \"error\"}], \"groups\": [{\"group\",
\"done\", \"running\", \"failed\", \"pending\", \"best_return\"}]}.")]
pub struct StatusArgs {
    /// The grid folder.
    dir: PathBuf,
    /// One line per run as well.
    #[arg(long)]
    runs: bool,
    /// Print one JSON object instead of tables.
    #[arg(long)]
    json: bool,
}

/// Arguments of `csp grid report`.
#[derive(Args)]
#[command(after_help = "\
Examples:
  csp grid report runs/study
  csp grid report runs/study --reference LQR=200
  csp grid report runs/study --no-export --no-cross

For every env of the grid, its finished runs go through `csp compare`'s machinery with one group
per policy and setting: DIR/report/ENV/compare.{png,svg} (test return against env steps, mean
over the seeds with a min-max band), compare.{csv,md} (final test return per group, mean ± std,
per seed, wall time). Every finished CSP run is exported as `csp export --tasks test` does
(into DIR/report/ENV/banks/RUN.bin) and its bank measured beside the full agent. Every run with
a context is crossed as `csp eval --cross` and `csp export --cross` do: each test task with the
policy made for every test task (DIR/report/ENV/cross/RUN-agent.csv for the full agent,
RUN-bank.csv for a CSP run's exported bank, each with a heatmap), giving the adaptation gain.
DIR/report/ENV/runs.csv has every run's final and best return, selected paths, exported return,
adaptation gains and posterior separation, DIR/report/ENV/summary.md the table per group, and
DIR/report/README.md every env's table and plot. Unfinished runs are left out and counted.")]
pub struct ReportArgs {
    /// The grid folder.
    dir: PathBuf,
    /// A horizontal reference line, `LABEL=VALUE` (repeatable), e.g. `LQR=200`.
    #[arg(long = "reference", value_name = "LABEL=VALUE")]
    references: Vec<String>,
    /// Do not export the CSP runs (faster: curves, returns and the paths of metrics.csv only).
    #[arg(long)]
    no_export: bool,
    /// Do not cross the runs' contexts (no adaptation gains: faster).
    #[arg(long)]
    no_cross: bool,
    /// Mask choice of the exports (as `csp export --mask`).
    #[arg(long, default_value = "threshold")]
    mask: String,
    /// Episodes per return of the exports, and per cell of the cross matrices.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u64).range(1..))]
    episodes: u64,
    /// Which online context each task's z is inferred from, in the exports and the full
    /// agent's cross matrices (as `csp export --context`).
    #[arg(long, value_enum, default_value = "exploration")]
    context: crate::cli::bank::ContextArg,
}

/// Runs `csp grid ...`.
pub fn run(cmd: GridCommand) -> CliResult {
    match cmd {
        GridCommand::Plan(a) => plan_cmd(a),
        GridCommand::Run(a) => run_cmd(a),
        GridCommand::Slurm(a) => slurm_cmd(a),
        GridCommand::Status(a) => status_cmd(a),
        GridCommand::Report(a) => report_cmd(a),
    }
}

fn plan_cmd(a: PlanArgs) -> CliResult {
    let s = plan(&a.grid, &a.out)?;
    let grid = GridDir::new(&a.out);
    let total = grid.manifest()?.runs.len();
    outln!(
        "{}: {total} runs ({} new, {} kept as they were)",
        a.out.display(),
        s.added.len(),
        s.kept.len()
    )?;
    for r in &s.added {
        outln!("  new  {r}")?;
    }
    if !s.not_in_grid.is_empty() {
        outln!(
            "  {} run(s) planned before are not in this grid file; they stay in the grid",
            s.not_in_grid.len()
        )?;
    }
    outln!(
        "next: csp grid run {} --jobs N, or csp grid slurm {} --submit",
        a.out.display(),
        a.out.display()
    )?;
    Ok(())
}

fn counts_msg(c: &Counts) -> String {
    format!(
        "runs {}/{} done, {} running, {} failed, {} to start",
        c.done, c.runs, c.running, c.failed, c.queued
    )
}

fn run_cmd(a: RunArgs) -> CliResult {
    let grid = GridDir::new(&a.dir);
    // Refuse a bad folder before any signal handler or display is set up.
    grid.manifest_checked()?;
    let cores = allowed_cores();
    let jobs = a.jobs.map_or(cores.len(), |j| j as usize);
    let pin = !a.no_pin && have_taskset();
    if !a.no_pin && !pin {
        outln!("note: taskset (util-linux) not found; the runs are not pinned to cores")?;
    }
    if pin && jobs > cores.len() {
        outln!(
            "note: {jobs} jobs on {} cores: some cores take two runs",
            cores.len()
        )?;
    }
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        // A second signal ends the runner at once (its children go on and are waited for by
        // the next `csp grid run`); the first asks it to stop them.
        signal_hook::flag::register_conditional_shutdown(sig, 130, Arc::clone(&stop))?;
        signal_hook::flag::register(sig, Arc::clone(&stop))?;
    }
    let opts = LocalOptions {
        jobs,
        exe: std::env::current_exe()?,
        cores: if pin { cores } else { Vec::new() },
        retry_failed: !a.skip_failed,
        poll: Duration::from_millis(200),
    };
    let bar = if a.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::with_draw_target(Some(0), ProgressDrawTarget::stderr())
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{bar:30} it {pos}/{len} | {msg} | {elapsed_precise} ETA {eta_precise}",
        )
        .expect("valid template"),
    );
    let mut write_err = None;
    let mut on_event = |e: &Event, c: &Counts| {
        bar.set_length(c.iterations_total as u64);
        bar.set_position(c.iterations_done as u64);
        bar.set_message(counts_msg(c));
        let line = match e {
            Event::Started {
                run,
                core,
                from,
                total,
            } => Some(format!(
                "{} {run}{}{}",
                if *from == 0 { "start " } else { "resume" },
                if *from > 0 {
                    format!(" from its checkpoint at iteration {from}/{total}")
                } else {
                    String::new()
                },
                core.map(|c| format!(" (core {c})")).unwrap_or_default()
            )),
            Event::Finished {
                run,
                seconds,
                test_return,
            } => Some(format!(
                "done   {run} {}, test return {}",
                seconds.map_or_else(
                    || "(trained by another process)".to_string(),
                    |s| format!("in {s:.1} s")
                ),
                test_return.map_or_else(|| "-".into(), |r| format!("{r:.2}"))
            )),
            Event::Failed { run, error } => Some(format!("failed {run}: {error}")),
            Event::Waiting { run } => Some(format!(
                "wait   {run}: another process trains it (its train.log is locked)"
            )),
            Event::Tick => None,
        };
        if let Some(line) = line {
            bar.suspend(|| {
                if let Err(e) = outln!("{line}") {
                    write_err.get_or_insert(e);
                }
            });
        }
    };
    let summary = run_local(&grid, &opts, &stop, &mut on_event)?;
    bar.finish_and_clear();
    if let Some(e) = write_err {
        return Err(e.into());
    }
    let total = grid.manifest()?.runs.len();
    let done = summary.already_done + summary.finished.len();
    outln!(
        "{}: {done} of {total} runs done ({} now, {} before), {} failed{}",
        a.dir.display(),
        summary.finished.len(),
        summary.already_done,
        summary.failed.len(),
        if summary.on_slurm.is_empty() {
            String::new()
        } else {
            format!(", {} left to Slurm", summary.on_slurm.len())
        }
    )?;
    if summary.stopped {
        return Err(format!(
            "interrupted: {} run(s) stopped; `csp grid run {}` resumes them from their checkpoints",
            summary.interrupted.len(),
            a.dir.display()
        )
        .into());
    }
    if !summary.failed.is_empty() {
        for (run, e) in &summary.failed {
            outln!("  failed {run}: {e}")?;
        }
        return Err(format!(
            "{} of {total} runs failed (their errors are above and in RUN/train.log)",
            summary.failed.len()
        )
        .into());
    }
    Ok(())
}

fn slurm_cmd(a: SlurmArgs) -> CliResult {
    let grid = GridDir::new(&a.dir);
    let exe = std::path::absolute(std::env::current_exe()?)?;
    let opts = SlurmOptions {
        partition: a.partition,
        time: a.time,
        cpus_per_task: a.cpus_per_task as usize,
        mem: a.mem,
        max_parallel: a.max_parallel.map(|m| m as usize),
        job_name: a.job_name,
        exe,
    };
    let Some(job) = write_job(&grid, &opts)? else {
        outln!(
            "{}: nothing to submit: every run is finished, running or queued",
            a.dir.display()
        )?;
        return Ok(());
    };
    outln!(
        "wrote {}: {} array task(s) ({} run(s) finished, {} running or queued, left out)",
        job.script.display(),
        job.runs.len(),
        job.done,
        job.active
    )?;
    if a.submit {
        let id = submit(&grid, &job)?;
        outln!(
            "submitted job {id} ({} tasks); `csp grid status {}` follows it",
            job.runs.len(),
            a.dir.display()
        )?;
    } else {
        outln!("submit with: sbatch {}", job.script.display())?;
    }
    Ok(())
}

fn status_cmd(a: StatusArgs) -> CliResult {
    let grid = GridDir::new(&a.dir);
    let st = status(&grid)?;
    let best = |b: Option<f64>| b.map_or_else(|| "-".to_string(), |b| format!("{b:.2}"));
    if a.json {
        let runs: Vec<serde_json::Value> = st
            .runs
            .iter()
            .map(|(spec, info)| {
                let (where_, error) = match &info.state {
                    RunState::Running { where_ } => (Some(where_.clone()), None),
                    RunState::Queued { job } => (Some(format!("slurm job {job}")), None),
                    RunState::Failed { error } => (None, Some(error.clone())),
                    _ => (None, None),
                };
                serde_json::json!({
                    "name": spec.name,
                    "group": spec.group(),
                    "state": info.state.word(),
                    "where": where_,
                    "iterations_done": info.iterations_done,
                    "iterations_total": info.iterations_total,
                    "best_return": info.best_return,
                    "error": error,
                })
            })
            .collect();
        let groups: Vec<serde_json::Value> = st
            .groups
            .iter()
            .map(|g| {
                serde_json::json!({
                    "group": g.group,
                    "done": g.done,
                    "running": g.running,
                    "failed": g.failed,
                    "pending": g.pending,
                    "best_return": g.best_return,
                })
            })
            .collect();
        outln!("{}", serde_json::json!({"runs": runs, "groups": groups}))?;
        return Ok(());
    }
    let t = st.totals();
    let queued = st
        .runs
        .iter()
        .filter(|(_, i)| matches!(i.state, RunState::Queued { .. }))
        .count();
    let interrupted = st
        .runs
        .iter()
        .filter(|(_, i)| i.state == RunState::Interrupted)
        .count();
    let mut detail = Vec::new();
    if interrupted > 0 {
        detail.push(format!("{interrupted} interrupted"));
    }
    if queued > 0 {
        detail.push(format!("{queued} queued on Slurm"));
    }
    outln!(
        "{}: {} runs: {} done, {} running, {} failed, {} pending{}",
        a.dir.display(),
        st.runs.len(),
        t.done,
        t.running,
        t.failed,
        t.pending,
        if detail.is_empty() {
            String::new()
        } else {
            format!(" ({})", detail.join(", "))
        }
    )?;
    if st.submissions > 0 && st.slurm_known == 0 {
        outln!(
            "({} Slurm submission(s); squeue and sacct report none of their tasks here)",
            st.submissions
        )?;
    }
    let width = st
        .groups
        .iter()
        .map(|g| g.group.len())
        .max()
        .unwrap_or(5)
        .max(5);
    outln!(
        "{:<width$}  {:>5}  {:>7}  {:>6}  {:>7}  {:>11}",
        "group",
        "done",
        "running",
        "failed",
        "pending",
        "best return"
    )?;
    for g in &st.groups {
        outln!(
            "{:<width$}  {:>5}  {:>7}  {:>6}  {:>7}  {:>11}",
            g.group,
            g.done,
            g.running,
            g.failed,
            g.pending,
            best(g.best_return)
        )?;
    }
    if a.runs {
        outln!()?;
        for (spec, info) in &st.runs {
            let where_ = match &info.state {
                RunState::Running { where_ } => format!(" ({where_})"),
                RunState::Queued { job } => format!(" (slurm job {job})"),
                _ => String::new(),
            };
            outln!(
                "{:<11} it {:>4}/{:<4} best {:>9}  {}{where_}",
                info.state.word(),
                info.iterations_done,
                info.iterations_total,
                best(info.best_return),
                spec.name
            )?;
        }
    }
    let failed: Vec<_> = st
        .runs
        .iter()
        .filter_map(|(s, i)| match &i.state {
            RunState::Failed { error } => Some((s, error)),
            _ => None,
        })
        .collect();
    if !failed.is_empty() {
        outln!("failed:")?;
        for (s, e) in failed {
            outln!("  {}: {e}", s.name)?;
        }
    }
    Ok(())
}

fn report_cmd(a: ReportArgs) -> CliResult {
    let references = super::bank::parse_references(&a.references)?;
    let mask = MaskChoice::parse(&a.mask).ok_or_else(|| {
        format!(
            "unknown mask choice `{}`; valid: bernoulli, threshold, best-of-K, rollout-best-of-K (K >= 1)",
            a.mask
        )
    })?;
    let grid = GridDir::new(&a.dir);
    grid.manifest_checked()?;
    let opts = ReportOptions {
        references,
        export: (!a.no_export).then_some(ExportOptions {
            mask,
            episodes: a.episodes as usize,
            seed: 0,
        }),
        context: a.context.into(),
        cross_episodes: (!a.no_cross).then_some(a.episodes as usize),
    };
    let mut write_err = None;
    let reports = report(&grid, &opts, &mut |run| {
        if let Err(e) = outln!("measure {run}") {
            write_err.get_or_insert(e);
        }
    })?;
    if let Some(e) = write_err {
        return Err(e.into());
    }
    for r in &reports {
        outln!(
            "\n{} ({} finished runs{}):",
            r.env,
            r.runs.len(),
            if r.unfinished > 0 {
                format!(", {} unfinished left out", r.unfinished)
            } else {
                String::new()
            }
        )?;
        out!("{}", crate::grid::report::summary_table(&r.groups))?;
        outln!(
            "wrote {}/{{compare.png,compare.svg,compare.csv,compare.md,runs.csv,summary.md}}",
            r.dir.display()
        )?;
    }
    outln!("\nwrote {}/report/README.md", grid.path().display())?;
    Ok(())
}
