//! Determinism: the same command with the same seed gives byte-identical results on the same
//! machine: config, metrics (all but the wall-clock column), formulas, networks, the exported
//! bank, the export report and the sweep table. What may differ across machines is in the
//! README ("Determinism").

mod common;

use common::{csp, metrics_without_wall, run_ok, scratch, train_tiny};
use std::path::Path;

fn export(run: &Path, out: &Path) {
    let mut c = csp();
    c.arg("export")
        .arg(run)
        .args(["--tasks", "test", "--episodes", "1"]);
    c.arg("--out").arg(out.join("bank.bin"));
    c.arg("--csv").arg(out.join("export.csv"));
    run_ok("csp export", &mut c);
}

fn sweep(run: &Path, out: &Path) {
    let mut c = csp();
    c.arg("sweep").arg(run);
    c.args(["--grid", "force_mag=2:18:2,length=0.2:0.9:2", "--out"])
        .arg(out);
    run_ok("csp sweep", &mut c);
}

fn bytes(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn same_seed_same_bytes() {
    let d = scratch("determinism");
    let (a, b) = (d.join("a"), d.join("b"));
    train_tiny("csp", 4, &a);
    train_tiny("csp", 4, &b);
    assert_eq!(bytes(&a.join("config.toml")), bytes(&b.join("config.toml")));
    assert_eq!(metrics_without_wall(&a), metrics_without_wall(&b));
    // Every row has one value per header column, and CSP's selected paths are its last column.
    let metrics = std::fs::read_to_string(a.join("metrics.csv")).unwrap();
    let header: Vec<&str> = metrics.lines().next().unwrap().split(',').collect();
    assert_eq!(header.last(), Some(&"csp_selected_paths"));
    for row in metrics.lines().skip(1) {
        let fields: Vec<&str> = row.split(',').collect();
        assert_eq!(
            fields.len(),
            header.len(),
            "row {row:?} vs header {header:?}"
        );
        let paths: f64 = fields.last().unwrap().parse().unwrap();
        assert!(paths > 0.0, "selected paths {paths} in {row:?}");
    }
    assert_eq!(
        bytes(&a.join("formulas.tsv")),
        bytes(&b.join("formulas.tsv"))
    );
    assert_eq!(
        bytes(&a.join("agent.bin")),
        bytes(&b.join("agent.bin")),
        "same saved agent"
    );
    let ta = csp_host::train::Trainer::load(&csp_host::train::RunDir::open(a.as_path())).unwrap();
    let tb = csp_host::train::Trainer::load(&csp_host::train::RunDir::open(b.as_path())).unwrap();
    assert_eq!(ta.agent.state(), tb.agent.state(), "same networks");
    assert_eq!(
        ta.state.sac.as_ref().unwrap().state(),
        tb.state.sac.as_ref().unwrap().state(),
        "same critics and encoder"
    );

    for run in [&a, &b] {
        export(run, &run.join("export"));
        sweep(run, &run.join("sweep"));
    }
    let bank = bytes(&a.join("export/bank.bin"));
    assert_eq!(
        bank,
        bytes(&b.join("export/bank.bin")),
        "same exported bank"
    );
    assert_eq!(
        bytes(&a.join("export/export.csv")),
        bytes(&b.join("export/export.csv"))
    );
    assert_eq!(
        bytes(&a.join("sweep/sweep.csv")),
        bytes(&b.join("sweep/sweep.csv"))
    );
    // Exporting the same run again gives the same bytes too.
    export(&a, &d.join("again"));
    assert_eq!(bank, bytes(&d.join("again/bank.bin")));
    // A different seed gives a different run (the comparison above is not vacuous).
    let c = d.join("c");
    train_tiny("csp", 5, &c);
    assert_ne!(metrics_without_wall(&a), metrics_without_wall(&c));
    let _ = std::fs::remove_dir_all(d);
}

/// A run whose critic products are large enough to be split between threads (256 rows x 192 x
/// 192) gives the same metrics and formulas on 1 and on 2 threads, and records its count.
#[test]
fn the_thread_count_does_not_change_a_run() {
    let d = scratch("threads");
    let run = |threads: &str| {
        let out = d.join(format!("t{threads}"));
        let mut c = csp();
        c.args(["train", "--env", "cartpole-fl-ood", "--policy", "csp"]);
        c.args(["--preset", "quick", "--seed", "3", "--threads", threads]);
        c.args(["--force", "--quiet", "--out"]).arg(&out);
        for s in common::TINY {
            c.args(["--set", s]);
        }
        for s in [
            "schedule.num_iterations=1",
            "schedule.meta_batch=4",
            "schedule.batch_size=64",
            "sac.q_hidden=192,192",
        ] {
            c.args(["--set", s]);
        }
        run_ok(&format!("csp train --threads {threads}"), &mut c);
        out
    };
    let (one, two) = (run("1"), run("2"));
    let config = std::fs::read_to_string(two.join("config.toml")).unwrap();
    assert!(config.contains("\nthreads = 2\n"), "{config}");
    assert_eq!(metrics_without_wall(&one), metrics_without_wall(&two));
    assert_eq!(
        bytes(&one.join("formulas.tsv")),
        bytes(&two.join("formulas.tsv"))
    );
    let mut c = csp();
    c.args([
        "train",
        "--env",
        "cartpole-fl-ood",
        "--threads",
        "0",
        "--out",
    ])
    .arg(d.join("bad"));
    let o = c.output().unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("1..=256"), "{err}");
    assert!(
        !d.join("bad").exists(),
        "no run folder for a bad thread count"
    );
    let _ = std::fs::remove_dir_all(d);
}
