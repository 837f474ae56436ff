//! Helpers shared by the csp-host integration tests.
#![allow(dead_code)]

use std::path::Path;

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
