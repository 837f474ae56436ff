//! Run folders of the first format (flat `config.toml`, checkpoint format 1: one record, loss
//! values without names, the twin critics' parameters layer by layer) keep working.
//!
//! The fixture `tests/fixtures/checkpoint-v1/run` is a tiny CSP run on cartpole-fl-ood (seed 5,
//! 3 iterations, stopped after 2) written by the build before the configuration had sections;
//! `full-metrics.csv` and `full-formulas.tsv` are that build's uninterrupted 3-iteration run.

mod common;

use common::{checkpoint_fixture, copy_fixture_run, metrics_without_wall, without_wall};
use csp_host::train::{CHECKPOINT_FORMAT, CspAgent, RunDir, Trainer};
use std::path::PathBuf;
use std::process::Command;

fn fixture() -> PathBuf {
    checkpoint_fixture("v1")
}

/// A scratch copy of the fixture run.
fn copy_run(name: &str) -> PathBuf {
    copy_fixture_run("v1", name)
}

#[test]
fn a_format_1_checkpoint_loads_with_named_columns() {
    let dir = copy_run("load");
    let t = Trainer::load(&RunDir::open(&dir)).unwrap();
    assert_eq!(t.state.iteration, 2);
    assert_eq!(t.cfg.train.schedule.num_iterations, 3);
    assert_eq!(t.cfg.train.csp.context_hidden, 4);
    assert_eq!(t.cfg.train.schedule.replay_buffer_size, 10);
    // The rows come back with the names of the run's metrics.csv header, in its order, and the
    // values it printed.
    let csv = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    assert_eq!(
        csp_host::train::metrics_csv(&t.state.metrics)
            .lines()
            .map(|l| {
                let mut f: Vec<&str> = l.split(',').collect();
                f.remove(2);
                f.join(",")
            })
            .collect::<Vec<_>>(),
        metrics_without_wall(&dir)
    );
    assert!(csv.lines().next().unwrap().ends_with("csp_selected_paths"));
    // Saved again, it is a checkpoint of the current format.
    assert_eq!(t.checkpoint(0.0).format, CHECKPOINT_FORMAT);
    // Export's typed agent reads it too (there is no agent.bin in a format-1 run).
    let agent = CspAgent::load(&RunDir::open(&dir)).unwrap();
    assert_eq!(agent.policy.sizes().obs_dim, 4);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_format_1_run_resumes_and_exports() {
    let dir = copy_run("resume");
    let o = Command::new(env!("CARGO_BIN_EXE_csp"))
        .args(["train", "--quiet", "--resume"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rows = metrics_without_wall(&dir);
    let full = without_wall(&std::fs::read_to_string(fixture().join("full-metrics.csv")).unwrap());
    assert_eq!(rows.len(), full.len(), "header and three iterations");
    assert_eq!(rows[..3], full[..3], "the header and the two stored rows");
    // The resumed iteration recomputes with burn's matrix kernels, which gemm picks per CPU: its
    // expected row and formulas were computed by this build from the fixture's checkpoint on an
    // AVX2 machine without AVX-512 (the format-1 writer's own third iteration used the
    // element-wise kernels of its time), so the same bits are only expected on a CPU of that
    // kind.
    #[cfg(target_arch = "x86_64")]
    if !std::arch::is_x86_feature_detected!("avx512f") {
        assert_eq!(
            rows[3], full[3],
            "the resumed iteration continues the run exactly"
        );
        let formulas = std::fs::read_to_string(dir.join("formulas.tsv")).unwrap();
        let want = std::fs::read_to_string(fixture().join("full-formulas.tsv")).unwrap();
        assert_eq!(formulas, want);
    }
    assert!(
        dir.join("agent.bin").exists(),
        "the resumed run saves its agent"
    );
    let o = Command::new(env!("CARGO_BIN_EXE_csp"))
        .arg("export")
        .arg(&dir)
        .args(["--tasks", "test", "--episodes", "1", "--out"])
        .arg(dir.join("bank.bin"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let _ = std::fs::remove_dir_all(&dir);
}
