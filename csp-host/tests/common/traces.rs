//! Reading the Gymnasium traces that the parity tests replay (`tests/fixtures/<kind>/*.json`,
//! written by the recorders in `tools/`). Included with `#[path]` by each parity test.

// Each parity test uses a subset of these helpers.
#![allow(dead_code)]

use serde_json::Value;
use std::path::{Path, PathBuf};

/// The traces of `tests/fixtures/<kind>`, as (file stem, parsed JSON), sorted by name.
///
/// Panics (the test fails) when the folder is missing, a file does not parse, or there are fewer
/// than `at_least` traces: a parity test that replays nothing must not pass.
pub fn load(kind: &str, at_least: usize) -> Vec<(String, Value)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(kind);
    let mut paths: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    paths.sort();
    assert!(
        paths.len() >= at_least,
        "expected at least {at_least} traces in {}, found {}",
        dir.display(),
        paths.len()
    );
    paths
        .iter()
        .map(|p| {
            let text = std::fs::read_to_string(p)
                .unwrap_or_else(|e| panic!("cannot read {}: {e}", p.display()));
            let value = serde_json::from_str(&text)
                .unwrap_or_else(|e| panic!("{} is not JSON: {e}", p.display()));
            (p.file_stem().unwrap().to_string_lossy().into_owned(), value)
        })
        .collect()
}

/// A JSON array of numbers as f64.
pub fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("a JSON array")
        .iter()
        .map(|x| x.as_f64().expect("a number"))
        .collect()
}

/// A JSON array of numbers that must each be exactly an f32 (actions, CartPole observations).
pub fn f32s(v: &Value) -> Vec<f32> {
    f64s(v)
        .into_iter()
        .map(|f| {
            let g = f as f32;
            assert_eq!(f64::from(g), f, "fixture value {f} is not an f32");
            g
        })
        .collect()
}
