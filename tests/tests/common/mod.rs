//! Helpers of the CLI tests: the `csp` binary, scratch folders and seconds-long trainings.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Training options that make a run of a few seconds (two iterations, small networks).
pub const TINY: &[&str] = &[
    "schedule.num_iterations=2",
    "schedule.num_train_steps_per_itr=20",
    "collect.num_initial_steps=200",
    "collect.num_steps_prior=100",
    "collect.num_extra_rl_steps_posterior=100",
    "eval.num_steps_per_eval=200",
    "sac.q_hidden=32,32",
    "encoder.hidden=32,32",
    "csp.context_hidden=16",
    "csp.std_hidden=16",
];

/// The `csp` command line (this crate's copy of the CLI binary).
pub fn csp() -> Command {
    Command::new(env!("CARGO_BIN_EXE_csp-e2e"))
}

/// A fresh, empty scratch folder for this test binary.
pub fn scratch(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("scratch folder");
    d
}

/// Runs `c`, panicking with its output when it fails.
pub fn run_ok(what: &str, c: &mut Command) -> Output {
    let o = c.output().unwrap_or_else(|e| panic!("{what}: {e}"));
    assert!(
        o.status.success(),
        "{what} failed: {}\n{}",
        String::from_utf8_lossy(&o.stderr),
        String::from_utf8_lossy(&o.stdout)
    );
    o
}

/// Trains a seconds-long run of `policy` on cartpole-fl-ood with `seed` into `out`.
pub fn train_tiny(policy: &str, seed: u64, out: &Path) {
    let mut c = csp();
    c.args(["train", "--env", "cartpole-fl-ood", "--policy", policy]);
    c.args(["--preset", "quick", "--seed", &seed.to_string()]);
    c.args(["--force", "--quiet", "--out"]).arg(out);
    for s in TINY {
        c.args(["--set", s]);
    }
    run_ok(&format!("csp train --policy {policy} (tiny)"), &mut c);
}

/// metrics.csv without its wall-clock column (the one value that depends on timing).
pub fn metrics_without_wall(dir: &Path) -> String {
    let text = std::fs::read_to_string(dir.join("metrics.csv")).expect("metrics.csv");
    let mut out = String::new();
    for l in text.lines() {
        let kept: Vec<&str> = l
            .split(',')
            .enumerate()
            .filter(|(i, _)| *i != 2)
            .map(|(_, v)| v)
            .collect();
        out.push_str(&kept.join(","));
        out.push('\n');
    }
    out
}
