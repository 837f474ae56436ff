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
