//! `csp grid slurm`: a grid's unfinished runs as one Slurm job array, one array task per run,
//! each `csp train --resume RUN` (which starts a run that has only its `config.toml` and
//! continues one that has a checkpoint), its output appended to the run's `train.log` under the
//! same lock the local runner takes. With `--submit` the script goes to `sbatch` and the job id
//! into the manifest; [`tasks`] asks `squeue` and `sacct` what became of each submitted run.

use super::state::{LOG_FILE, RunState, SlurmTask, inspect};
use super::{GridDir, GridError, Manifest, SlurmSubmission, io_err, unix_now};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The folder of job scripts and Slurm's own output inside a grid folder.
pub const SLURM_DIR: &str = "slurm";
/// The exit code of an array task that found its run trained by another process.
pub const BUSY_EXIT: i32 = 75;

/// The `#SBATCH` settings of a job script.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct SlurmOptions {
    /// `--partition`.
    pub partition: Option<String>,
    /// `--time` (Slurm's formats: `MM`, `HH:MM:SS`, `D-HH`, ...).
    pub time: Option<String>,
    /// `--cpus-per-task`.
    pub cpus_per_task: usize,
    /// `--mem`, e.g. `4G`.
    pub mem: Option<String>,
    /// At most this many array tasks at once (`--array=0-N%M`).
    pub max_parallel: Option<usize>,
    /// `--job-name`.
    pub job_name: String,
    /// The `csp` binary the tasks run (`CSP_BIN` in the task's environment overrides it).
    pub exe: PathBuf,
}

/// What [`write_job`] wrote.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Job {
    /// The job script.
    pub script: PathBuf,
    /// The runs, by array index.
    pub runs: Vec<String>,
    /// Runs left out because they are finished.
    pub done: usize,
    /// Runs left out because a process or Slurm has them (running or queued).
    pub active: usize,
}

/// `'text'` for bash.
fn quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

/// A value of an `#SBATCH` line: one word, no quotes needed or allowed.
fn check_word(what: &str, v: &str) -> Result<(), GridError> {
    if v.is_empty()
        || v.chars()
            .any(|c| c.is_whitespace() || "'\"\\$`".contains(c))
    {
        return Err(GridError::Slurm {
            command: "csp grid slurm".into(),
            why: format!("{what} `{v}` is not one word of plain characters"),
        });
    }
    Ok(())
}

/// The job script for `runs` (absolute run folders) of the grid at `grid_abs`.
pub fn script_text(
    grid_abs: &Path,
    runs: &[PathBuf],
    output: &Path,
    o: &SlurmOptions,
) -> Result<String, GridError> {
    let mut s = String::from("#!/bin/bash\n");
    s.push_str(&format!(
        "# csp grid: {} run(s) of {}, one array task per run (written by `csp grid slurm`).\n\
         # Each task runs `csp train --resume RUN`: a run that has only its config.toml starts\n\
         # from the beginning, a run with a checkpoint continues from it. Its output is appended\n\
         # to RUN/{LOG_FILE}; Slurm's own messages go to the --output file below.\n",
        runs.len(),
        grid_abs.display()
    ));
    check_word("--job-name", &o.job_name)?;
    s.push_str(&format!("#SBATCH --job-name={}\n", o.job_name));
    let last = runs.len().saturating_sub(1);
    let limit = o.max_parallel.map(|m| format!("%{m}")).unwrap_or_default();
    s.push_str(&format!("#SBATCH --array=0-{last}{limit}\n"));
    s.push_str("#SBATCH --ntasks=1\n");
    s.push_str(&format!("#SBATCH --cpus-per-task={}\n", o.cpus_per_task));
    if let Some(p) = &o.partition {
        check_word("--partition", p)?;
        s.push_str(&format!("#SBATCH --partition={p}\n"));
    }
    if let Some(t) = &o.time {
        check_word("--time", t)?;
        s.push_str(&format!("#SBATCH --time={t}\n"));
    }
    if let Some(m) = &o.mem {
        check_word("--mem", m)?;
        s.push_str(&format!("#SBATCH --mem={m}\n"));
    }
    let out = output.display().to_string();
    check_word("the output path", &out)?;
    s.push_str(&format!("#SBATCH --output={out}\n"));
    s.push_str("set -euo pipefail\n");
    s.push_str(&format!(
        "CSP=\"${{CSP_BIN:-{}}}\"\n",
        o.exe.display().to_string().replace('"', "\\\"")
    ));
    s.push_str("RUNS=(\n");
    for r in runs {
        s.push_str(&format!("  {}\n", quote(&r.display().to_string())));
    }
    s.push_str(")\n");
    s.push_str("RUN=\"${RUNS[$SLURM_ARRAY_TASK_ID]}\"\n");
    s.push_str(&format!("exec >>\"$RUN/{LOG_FILE}\" 2>&1\n"));
    s.push_str(
        "echo \"== csp grid slurm: job ${SLURM_ARRAY_JOB_ID}_${SLURM_ARRAY_TASK_ID} on $(hostname), unix time $(date +%s)\"\n",
    );
    s.push_str(&format!(
        "# The lock on the log keeps a second process off the run (a local `csp grid run`, a\n\
         # second submission); exit code {BUSY_EXIT} says the run was busy.\n\
         exec flock --timeout 30 --conflict-exit-code {BUSY_EXIT} \"$RUN/{LOG_FILE}\" \"$CSP\" train --quiet --resume \"$RUN\"\n"
    ));
    Ok(s)
}

/// Writes the job script of every run of the grid that is not finished, running or queued, into
/// `GRID/slurm/job-K.sbatch`. `None` when there is nothing to run.
pub fn write_job(grid: &GridDir, o: &SlurmOptions) -> Result<Option<Job>, GridError> {
    let manifest = grid.manifest_checked()?;
    let slurm = tasks(&manifest);
    let (mut runs, mut done, mut active) = (Vec::new(), 0, 0);
    for spec in &manifest.runs {
        match inspect(grid, spec, slurm.get(&spec.name))?.state {
            RunState::Done => done += 1,
            RunState::Running { .. } | RunState::Queued { .. } => active += 1,
            RunState::Failed { .. } | RunState::Interrupted | RunState::Pending => {
                runs.push(spec.name.clone());
            }
        }
    }
    if runs.is_empty() {
        return Ok(None);
    }
    let abs = std::path::absolute(grid.path()).map_err(io_err(grid.path()))?;
    let dir = abs.join(SLURM_DIR);
    std::fs::create_dir_all(&dir).map_err(io_err(&dir))?;
    let k = (1..)
        .find(|k| !dir.join(format!("job-{k}.sbatch")).exists())
        .expect("a free name");
    let script = dir.join(format!("job-{k}.sbatch"));
    let output = dir.join(format!("job-{k}-%A_%a.out"));
    let folders: Vec<PathBuf> = runs
        .iter()
        .map(|r| abs.join(super::RUNS_DIR).join(r))
        .collect();
    let text = script_text(&abs, &folders, &output, o)?;
    crate::io::write_atomic(&script, text.as_bytes()).map_err(io_err(&script))?;
    Ok(Some(Job {
        script,
        runs,
        done,
        active,
    }))
}

/// Submits `job` with `sbatch` and records the submission in the manifest; returns the job id.
pub fn submit(grid: &GridDir, job: &Job) -> Result<String, GridError> {
    let out = match Command::new("sbatch")
        .arg("--parsable")
        .arg(&job.script)
        .output()
    {
        Ok(o) => o,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(GridError::NoSbatch {
                script: job.script.clone(),
            });
        }
        Err(source) => {
            return Err(GridError::Spawn {
                command: "sbatch".into(),
                source,
            });
        }
    };
    let command = format!("sbatch {}", job.script.display());
    if !out.status.success() {
        return Err(GridError::Slurm {
            command,
            why: one_line(&String::from_utf8_lossy(&out.stderr)),
        });
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let id = stdout
        .trim()
        .split(';')
        .next()
        .filter(|id| !id.is_empty() && id.chars().all(|c| c.is_ascii_digit()))
        .ok_or_else(|| GridError::Slurm {
            command: command.clone(),
            why: format!("no job id in its answer `{}`", stdout.trim()),
        })?
        .to_string();
    let mut manifest = grid.manifest()?;
    let abs = std::path::absolute(grid.path()).map_err(io_err(grid.path()))?;
    let script = job
        .script
        .strip_prefix(&abs)
        .unwrap_or(&job.script)
        .display()
        .to_string();
    manifest.slurm.push(SlurmSubmission {
        job_id: id.clone(),
        script,
        runs: job.runs.clone(),
        submitted_unix: unix_now(),
    });
    grid.write_manifest(&manifest)?;
    Ok(id)
}

/// The lines of a message as one.
fn one_line(s: &str) -> String {
    s.lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect::<Vec<_>>()
        .join("; ")
}

/// `JOB_INDEX -> state` from `squeue` (jobs Slurm still holds) and `sacct` (the accounting
/// database), for the given job ids. A command that is missing or fails adds nothing.
fn query(job_ids: &[&str]) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    if job_ids.is_empty() {
        return out;
    }
    let parse = |text: &str, out: &mut BTreeMap<String, String>| {
        for line in text.lines() {
            let Some((id, state)) = line.trim().split_once('|') else {
                continue;
            };
            // Pending arrays appear as `JOB_[0-3]` in sacct: their tasks are not known yet.
            if id.contains('[') || !id.contains('_') {
                continue;
            }
            let state = state.split_whitespace().next().unwrap_or("").to_string();
            out.entry(id.to_string()).or_insert(state);
        }
    };
    // One job at a time: squeue refuses a whole list when one id is no longer known.
    for id in job_ids {
        if let Ok(o) = Command::new("squeue")
            .args(["--noheader", "--array", "--states=all", "--format=%i|%T"])
            .arg(format!("--jobs={id}"))
            .output()
            && o.status.success()
        {
            parse(&String::from_utf8_lossy(&o.stdout), &mut out);
        }
    }
    if let Ok(o) = Command::new("sacct")
        .args([
            "--noheader",
            "--parsable2",
            "--allocations",
            "--format=JobID,State",
        ])
        .arg(format!("--jobs={}", job_ids.join(",")))
        .output()
        && o.status.success()
    {
        parse(&String::from_utf8_lossy(&o.stdout), &mut out);
    }
    out
}

/// What Slurm says of the latest submission of each submitted run (runs Slurm knows nothing
/// about are left out).
pub fn tasks(manifest: &Manifest) -> BTreeMap<String, SlurmTask> {
    let ids: Vec<&str> = manifest.slurm.iter().map(|s| s.job_id.as_str()).collect();
    let states = query(&ids);
    let mut out = BTreeMap::new();
    let mut seen = std::collections::BTreeSet::new();
    for sub in manifest.slurm.iter().rev() {
        for (i, run) in sub.runs.iter().enumerate() {
            if !seen.insert(run.clone()) {
                continue;
            }
            let job = format!("{}_{i}", sub.job_id);
            if let Some(state) = states.get(&job) {
                out.insert(
                    run.clone(),
                    SlurmTask {
                        job,
                        state: state.clone(),
                        submitted_unix: sub.submitted_unix,
                    },
                );
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_script_has_the_options_and_one_task_per_run() {
        let o = SlurmOptions {
            partition: Some("cpu".into()),
            time: Some("02:00:00".into()),
            cpus_per_task: 2,
            mem: None,
            max_parallel: Some(4),
            job_name: "csp-grid".into(),
            exe: "/opt/csp/bin/csp".into(),
        };
        let runs = [PathBuf::from("/g/runs/a"), PathBuf::from("/g/runs/it's")];
        let s = script_text(
            Path::new("/g"),
            &runs,
            Path::new("/g/slurm/o-%A_%a.out"),
            &o,
        )
        .unwrap();
        for line in [
            "#SBATCH --array=0-1%4",
            "#SBATCH --partition=cpu",
            "#SBATCH --time=02:00:00",
            "#SBATCH --cpus-per-task=2",
            "#SBATCH --output=/g/slurm/o-%A_%a.out",
            "  '/g/runs/it'\\''s'",
            "CSP=\"${CSP_BIN:-/opt/csp/bin/csp}\"",
        ] {
            assert!(s.lines().any(|l| l == line), "missing `{line}` in\n{s}");
        }
        assert!(s.contains("train --quiet --resume \"$RUN\""));
        assert!(!s.contains("--mem"));
        let bad = SlurmOptions {
            partition: Some("a b".into()),
            ..o
        };
        assert!(script_text(Path::new("/g"), &runs, Path::new("/g/o"), &bad).is_err());
    }
}
