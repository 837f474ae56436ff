//! Run folders of checkpoint format 2 (written before SAC could learn its entropy weight) keep
//! working: they load with a fixed alpha, resume where they stopped and export.
//!
//! The fixture `tests/fixtures/checkpoint-v2/run` is a tiny CSP run on cartpole-fl-ood (seed 5,
//! 2 iterations) written by the last build of format 2 (commit 8fa8530); `full-metrics.csv`
//! and `full-formulas.tsv` are that build's continuation of it to 3 iterations
//! (`csp train --resume RUN --iterations 3`).

mod common;

use common::{checkpoint_fixture, copy_fixture_run, metrics_without_wall, without_wall};
use csp_host::train::{CHECKPOINT_FORMAT, RunDir, Trainer};
use std::path::PathBuf;
use std::process::Command;

fn fixture() -> PathBuf {
    checkpoint_fixture("v2")
}

/// A scratch copy of the fixture run.
fn copy_run(name: &str) -> PathBuf {
    copy_fixture_run("v2", name)
}

#[test]
fn a_format_2_checkpoint_loads_with_a_fixed_alpha() {
    let dir = copy_run("load");
    let bytes = std::fs::read(dir.join("checkpoint.bin")).unwrap();
    assert_eq!(bytes[0], 2, "the fixture is of format 2");
    let t = Trainer::load(&RunDir::open(&dir)).unwrap();
    assert_eq!(t.state.iteration, 2);
    assert!(!t.cfg.train.sac.learn_alpha);
    let sac = t.state.sac.as_ref().expect("a CSP run has optimisers");
    assert_eq!(sac.alpha(), t.cfg.train.sac.alpha);
    let ck = t.checkpoint(0.0);
    assert_eq!(ck.format, CHECKPOINT_FORMAT);
    assert_eq!(ck.train.sac.unwrap().alpha, None);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_format_2_run_resumes_and_exports() {
    let dir = copy_run("resume");
    let o = Command::new(env!("CARGO_BIN_EXE_csp"))
        .args(["train", "--quiet", "--iterations", "3", "--resume"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rows = metrics_without_wall(&dir);
    let full = without_wall(&std::fs::read_to_string(fixture().join("full-metrics.csv")).unwrap());
    assert_eq!(rows.len(), full.len(), "header and three iterations");
    assert_eq!(rows[..3], full[..3], "the header and the two stored rows");
    // No `alpha` column: the run's alpha stays fixed.
    assert!(!rows[0].split(',').any(|c| c == "alpha"), "{}", rows[0]);
    // gemm picks its matrix kernels per CPU, and the fixture's continuation was computed on a
    // CPU with AVX-512, so the same bits are only expected on a CPU of that kind.
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        assert_eq!(
            rows[3], full[3],
            "the resumed iteration continues the run exactly"
        );
        let formulas = std::fs::read_to_string(dir.join("formulas.tsv")).unwrap();
        let want = std::fs::read_to_string(fixture().join("full-formulas.tsv")).unwrap();
        assert_eq!(formulas, want);
    }
    // Saved again, the checkpoint is of the current format.
    let bytes = std::fs::read(dir.join("checkpoint.bin")).unwrap();
    assert_eq!(u32::from(bytes[0]), CHECKPOINT_FORMAT);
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
