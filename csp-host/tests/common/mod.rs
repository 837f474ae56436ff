//! Helpers shared by the csp-host integration tests.
#![allow(dead_code)]

use std::path::Path;

/// Settings that make a run take seconds.
pub const TINY: &[&str] = &[
    "schedule.num_iterations=4",
    "collect.num_initial_steps=200",
    "collect.num_tasks_sample=2",
    "collect.num_steps_prior=100",
    "collect.num_extra_rl_steps_posterior=100",
    "schedule.num_train_steps_per_itr=30",
    "schedule.meta_batch=4",
    "schedule.batch_size=32",
    "encoder.embedding_batch_size=16",
    "pearl.hidden=16,16",
    "sac.q_hidden=32,32",
    "encoder.hidden=16",
    "eval.every=2",
    "schedule.checkpoint_every=2",
];

/// `csp train --quiet` of a [`TINY`] run of `policy` on cartpole-fl-ood with `seed` into `out`;
/// more arguments can follow.
pub fn tiny_train(policy: &str, seed: u64, out: &Path) -> std::process::Command {
    let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_csp"));
    c.args([
        "train",
        "--env",
        "cartpole-fl-ood",
        "--policy",
        policy,
        "--quiet",
    ]);
    c.args(["--seed", &seed.to_string(), "--out"]).arg(out);
    for s in TINY {
        c.args(["--set", s]);
    }
    c
}

/// metrics.csv without the wall-clock column (the only one that depends on timing), one string
/// per line.
pub fn metrics_without_wall(dir: &Path) -> Vec<String> {
    without_wall(&std::fs::read_to_string(dir.join("metrics.csv")).unwrap())
}

/// The lines of a metrics.csv text without the wall-clock column.
pub fn without_wall(text: &str) -> Vec<String> {
    text.lines()
        .map(|l| {
            l.split(',')
                .enumerate()
                .filter(|(i, _)| *i != 2)
                .map(|(_, v)| v)
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect()
}

/// A scratch copy, named after `kind` and `name`, of the checkpoint fixture run
/// `tests/fixtures/checkpoint-KIND/run` (tests must not write into the repository).
pub fn copy_fixture_run(kind: &str, name: &str) -> std::path::PathBuf {
    let run = checkpoint_fixture(kind).join("run");
    let d = std::env::temp_dir().join(format!("csp-{kind}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    for f in ["config.toml", "checkpoint.bin", "metrics.csv"] {
        std::fs::copy(run.join(f), d.join(f)).unwrap();
    }
    d
}

/// The checkpoint fixture folder `tests/fixtures/checkpoint-KIND`.
pub fn checkpoint_fixture(kind: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("tests/fixtures/checkpoint-{kind}"))
}
