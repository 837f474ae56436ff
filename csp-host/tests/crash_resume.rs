//! Crash-safe training: `csp train` is killed with SIGKILL at random moments and while a
//! checkpoint is being written, resumed with `csp train --resume` each time, and must end with
//! the metrics and networks of an uninterrupted run with the same seed. After every kill, every
//! file of the run folder is whole (it parses completely); the temporary files of an interrupted
//! write are deleted by the resume.

mod common;

use common::metrics_without_wall;
use csp_host::config::RunConfig;
use csp_host::train::{LoadedAgent, RunDir, Trainer};
use csp_test_kit::SplitMix;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A run of a second or less with a checkpoint every iteration, so kills land between, during
/// and after checkpoint writes.
const TINY: &[&str] = &[
    "schedule.num_iterations=10",
    "collect.num_initial_steps=200",
    "collect.num_tasks_sample=2",
    "collect.num_steps_prior=100",
    "collect.num_extra_rl_steps_posterior=100",
    "schedule.num_train_steps_per_itr=40",
    "schedule.meta_batch=4",
    "schedule.batch_size=32",
    "encoder.embedding_batch_size=16",
    "pearl.hidden=16,16",
    "sac.q_hidden=32,32",
    "encoder.hidden=16",
    "eval.every=2",
    "schedule.checkpoint_every=1",
];

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("csp-crash-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn fresh(out: &Path, force: bool) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_csp"));
    c.args(["train", "--env", "cartpole-fl-ood", "--policy", "pearl"]);
    c.args(["--seed", "5", "--quiet", "--out"]).arg(out);
    if force {
        c.arg("--force");
    }
    for s in TINY {
        c.args(["--set", s]);
    }
    c
}

fn resume(out: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_csp"));
    c.args(["train", "--quiet", "--resume"]).arg(out);
    c
}

fn spawn(mut c: Command) -> Child {
    c.stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("csp starts")
}

/// Asserts that every file of the run folder is whole; returns the stale temporaries seen.
fn assert_files_whole(dir: &Path) -> usize {
    let mut temporaries = 0;
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    for e in entries {
        let e = e.unwrap();
        let name = e.file_name().to_string_lossy().into_owned();
        let path = e.path();
        if name.starts_with('.') && (name.ends_with(".tmp") || name.ends_with(".tmp.png")) {
            temporaries += 1;
            continue;
        }
        let bytes = std::fs::read(&path).unwrap();
        match name.as_str() {
            "config.toml" => {
                RunConfig::from_toml(std::str::from_utf8(&bytes).unwrap())
                    .unwrap_or_else(|e| panic!("config.toml does not parse: {e}"));
            }
            "metrics.csv" | "formulas.tsv" => {
                let text = std::str::from_utf8(&bytes).unwrap();
                assert!(text.ends_with('\n'), "{name} ends mid-line");
                let sep = if name.ends_with(".csv") { ',' } else { '\t' };
                let mut lines = text.lines();
                let fields = lines.next().unwrap().split(sep).count();
                for l in lines {
                    assert!(
                        l.split(sep).count() == fields || sep == '\t',
                        "{name}: row {l:?} has the wrong field count"
                    );
                }
            }
            "checkpoint.bin" => {
                Trainer::load(&RunDir::open(dir))
                    .unwrap_or_else(|e| panic!("checkpoint does not load: {e}"));
            }
            "agent.bin" => {
                LoadedAgent::load(&RunDir::open(dir))
                    .unwrap_or_else(|e| panic!("agent.bin does not load: {e}"));
            }
            "curve.png" => {
                assert!(bytes.starts_with(b"\x89PNG"), "curve.png header");
                assert!(
                    bytes.len() > 12 && &bytes[bytes.len() - 8..bytes.len() - 4] == b"IEND",
                    "curve.png is cut short"
                );
            }
            "curve.svg" => {
                let text = std::str::from_utf8(&bytes).unwrap();
                assert!(
                    text.trim_end().ends_with("</svg>"),
                    "curve.svg is cut short"
                );
            }
            other => panic!("unexpected file {other} in the run folder"),
        }
    }
    temporaries
}

/// Waits until `child` has run `delay`, or (when `on_checkpoint_write`) until a temporary file
/// of `checkpoint.bin` appears, then kills it with SIGKILL. Returns `true` when it was killed,
/// `false` when it exited by itself first (and then asserts success).
fn kill_later(child: &mut Child, dir: &Path, delay: Duration, on_checkpoint_write: bool) -> bool {
    let start = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            let mut err = String::new();
            use std::io::Read as _;
            child.stderr.take().unwrap().read_to_string(&mut err).ok();
            assert!(status.success(), "csp train failed by itself: {err}");
            return false;
        }
        let writing = on_checkpoint_write
            && std::fs::read_dir(dir).is_ok_and(|d| {
                d.filter_map(|e| e.ok()).any(|e| {
                    let n = e.file_name().to_string_lossy().into_owned();
                    n.starts_with(".checkpoint.bin.") && n.ends_with(".tmp")
                })
            });
        if writing || (!on_checkpoint_write && start.elapsed() >= delay) {
            child.kill().unwrap(); // SIGKILL on Unix
            child.wait().unwrap();
            return true;
        }
        if on_checkpoint_write && start.elapsed() > Duration::from_secs(120) {
            panic!("no checkpoint write seen in 120 s");
        }
        std::thread::sleep(Duration::from_micros(200));
    }
}

#[test]
fn sigkill_at_random_moments_then_resume_gives_the_uninterrupted_result() {
    let reference = tmp("reference");
    let started = Instant::now();
    let o = fresh(&reference, false).output().unwrap();
    // The random kills land within the first fifth of an uninterrupted run's time, so that a
    // dozen land on a fast machine as on a slow one (the run takes well under a second on a
    // fast one).
    let window_ms = (started.elapsed().as_millis() as u64 / 5).max(10);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let want = metrics_without_wall(&reference);
    assert_eq!(want.len(), 11, "header + 10 iterations");

    let dir = tmp("killed");
    let mut rng = SplitMix(0x5EED);
    let (mut kills, mut during_write, mut temporaries) = (0, 0, 0);
    let mut child = spawn(fresh(&dir, false));
    loop {
        // Alternate: kill as soon as a checkpoint write starts, or after a random delay (before
        // the config exists, mid-iteration, mid-write, after the run).
        let on_write = kills % 3 == 1 && kills < 12;
        let delay = Duration::from_millis(rng.next_u64() % window_ms);
        let killed = kills < 12 && kill_later(&mut child, &dir, delay, on_write);
        if !killed {
            if kills >= 12 {
                let status = child.wait().unwrap();
                assert!(status.success(), "the last resume failed");
            }
            break;
        }
        kills += 1;
        during_write += usize::from(on_write);
        temporaries += assert_files_whole(&dir);
        child = if dir.join("config.toml").exists() {
            spawn(resume(&dir))
        } else {
            // Killed before the run folder held its configuration: there is nothing to resume
            // yet, so the same command starts it again.
            spawn(fresh(&dir, true))
        };
    }
    assert!(
        kills >= 4,
        "only {kills} kills landed: the run is too short for this test"
    );
    assert!(
        during_write >= 1,
        "no kill landed during a checkpoint write"
    );
    assert_files_whole(&dir);
    let left: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| {
            let n = e.file_name().to_string_lossy().into_owned();
            n.ends_with(".tmp") || n.ends_with(".tmp.png")
        })
        .collect();
    assert!(left.is_empty(), "temporaries left after the final resume");
    eprintln!(
        "{kills} SIGKILLs ({during_write} during checkpoint writes), {temporaries} interrupted writes seen"
    );

    assert_eq!(
        metrics_without_wall(&dir),
        want,
        "same metrics as the uninterrupted run"
    );
    let a = Trainer::load(&RunDir::open(&reference)).unwrap();
    let b = Trainer::load(&RunDir::open(&dir)).unwrap();
    assert_eq!(a.agent.state(), b.agent.state(), "same policy");
    assert_eq!(
        a.state.sac.as_ref().unwrap().state(),
        b.state.sac.as_ref().unwrap().state(),
        "same critics and encoder"
    );
    for d in [reference, dir] {
        let _ = std::fs::remove_dir_all(d);
    }
}
