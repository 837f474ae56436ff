//! Helpers shared by the csp-host integration tests.
#![allow(dead_code)]

use std::path::Path;

/// Settings that make a run take seconds.
pub const TINY: &[&str] = &[
    "num_iterations=4",
    "num_initial_steps=200",
    "num_tasks_sample=2",
    "num_steps_prior=100",
    "num_extra_rl_steps_posterior=100",
    "num_train_steps_per_itr=30",
    "meta_batch=4",
    "batch_size=32",
    "embedding_batch_size=16",
    "policy_hidden=16,16",
    "q_hidden=32,32",
    "encoder_hidden=16",
    "eval_every=2",
    "checkpoint_every=2",
];

/// metrics.csv without the wall-clock column (the only one that depends on timing), one string
/// per line.
pub fn metrics_without_wall(dir: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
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
