//! `csp grid slurm --submit` on a real one-node Slurm cluster on this machine
//! (`scripts/slurm-local.sh`: munged, MariaDB, slurmdbd, slurmctld, slurmd): the smoke grid's
//! two runs go to Slurm as a job array, `sacct` must report both tasks completed, and the run
//! folders must hold finished runs with the tasks' output in their logs. The daemons are stopped
//! at the end, pass or fail. When they cannot start, the test fails with their own error.
//!
//! Ignored in a plain `cargo test` (it needs root and the packages of `scripts/setup.sh`);
//! `scripts/test.sh` runs it: `cargo test -p csp-host --test grid_slurm -- --ignored --nocapture` (the daemons' start and
//! the whole test's wall time are printed).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Stops the daemons when the test ends, however it ends.
struct Cluster {
    state: PathBuf,
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let o = Command::new("bash")
            .arg(repo().join("scripts/slurm-local.sh"))
            .arg("stop")
            .env("CSP_SLURM_STATE", &self.state)
            .output();
        if let Ok(o) = o {
            eprintln!("{}", String::from_utf8_lossy(&o.stdout).trim());
        }
    }
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

#[test]
#[ignore = "needs root and Slurm's packages: scripts/test.sh runs it with --ignored"]
fn a_grid_submitted_to_slurm_completes_in_its_run_folders() {
    let t0 = Instant::now();
    let state = std::env::temp_dir().join(format!("csp-slurm-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&state);
    let cluster = Cluster {
        state: state.clone(),
    };
    // Ports of their own, so that a second test run on the machine does not collide with this.
    let base = 20_000 + (std::process::id() % 2_000) * 4;
    let o = Command::new("bash")
        .arg(repo().join("scripts/slurm-local.sh"))
        .arg("start")
        .env("CSP_SLURM_STATE", &state)
        .env("CSP_SLURM_PORT", base.to_string())
        .env("CSP_SLURM_DB_PORT", (base + 3).to_string())
        .output()
        .expect("bash runs");
    assert!(
        o.status.success(),
        "the Slurm daemons did not start:\n{}",
        text(&o)
    );
    let conf = String::from_utf8_lossy(&o.stdout)
        .lines()
        .find_map(|l| l.strip_prefix("SLURM_CONF=").map(PathBuf::from))
        .expect("slurm-local.sh prints SLURM_CONF");
    eprintln!(
        "{} ({:.1} s)",
        String::from_utf8_lossy(&o.stdout)
            .lines()
            .next()
            .unwrap_or(""),
        t0.elapsed().as_secs_f64()
    );
    let csp = || {
        let mut c = Command::new(env!("CARGO_BIN_EXE_csp"));
        c.env("SLURM_CONF", &conf);
        c
    };

    let grid = state.join("grid");
    let smoke = repo().join("examples/grid-smoke.toml");
    let o = csp()
        .args(["grid", "plan"])
        .arg(&smoke)
        .arg("--out")
        .arg(&grid)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let o = csp()
        .args([
            "grid",
            "slurm",
            "--submit",
            "--time",
            "10",
            "--partition",
            "debug",
        ])
        .arg(&grid)
        .output()
        .unwrap();
    assert!(o.status.success(), "csp grid slurm --submit: {}", text(&o));
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    let job = out
        .lines()
        .find_map(|l| l.strip_prefix("submitted job "))
        .and_then(|l| l.split_whitespace().next())
        .unwrap_or_else(|| panic!("no job id in: {out}"))
        .to_string();
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(grid.join("grid.json")).unwrap()).unwrap();
    assert_eq!(manifest["slurm"][0]["job_id"], job.as_str(), "{manifest}");
    assert_eq!(
        manifest["slurm"][0]["runs"].as_array().unwrap().len(),
        2,
        "{manifest}"
    );

    // sacct reports both array tasks completed.
    let deadline = Instant::now() + Duration::from_secs(90);
    let finished = loop {
        let o = Command::new("sacct")
            .args(["--noheader", "--parsable2", "--allocations"])
            .args(["--format=JobID,State,ExitCode"])
            .arg(format!("--jobs={job}"))
            .env("SLURM_CONF", &conf)
            .output()
            .unwrap();
        let lines: Vec<String> = String::from_utf8_lossy(&o.stdout)
            .lines()
            .filter(|l| l.starts_with(&format!("{job}_")) && !l.contains('['))
            .map(str::to_string)
            .collect();
        let done = |l: &String| {
            let state = l.split('|').nth(1).unwrap_or("");
            !matches!(state, "PENDING" | "RUNNING" | "COMPLETING" | "CONFIGURING")
        };
        if lines.len() == 2 && lines.iter().all(done) {
            break lines;
        }
        assert!(
            Instant::now() < deadline,
            "sacct did not report the job's end in 90 s: {lines:?} {}",
            String::from_utf8_lossy(&o.stderr)
        );
        std::thread::sleep(Duration::from_millis(500));
    };
    for l in &finished {
        assert!(
            l.ends_with("|COMPLETED|0:0"),
            "task {l}; logs:\n{}",
            std::fs::read_to_string(grid.join("runs/cartpole-fl-ood__csp__s0/train.log"))
                .unwrap_or_default()
        );
    }

    // The run folders hold the finished runs, and the tasks' output is in their logs.
    for (i, seed) in [0, 1].iter().enumerate() {
        let run = grid.join(format!("runs/cartpole-fl-ood__csp__s{seed}"));
        for f in [
            "config.toml",
            "metrics.csv",
            "checkpoint.bin",
            "agent.bin",
            "curve.svg",
        ] {
            assert!(run.join(f).is_file(), "{} lacks {f}", run.display());
        }
        let metrics = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
        assert_eq!(metrics.lines().count(), 2, "one iteration: {metrics}");
        let log = std::fs::read_to_string(run.join("train.log")).unwrap();
        assert!(
            log.contains(&format!("csp grid slurm: job {job}_{i} on ")),
            "{log}"
        );
        assert!(log.contains("1 iterations"), "{log}");
    }
    let o = csp()
        .args(["grid", "status", "--json"])
        .arg(&grid)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let st: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for r in st["runs"].as_array().unwrap() {
        assert_eq!(r["state"], "done", "{r}");
    }
    // A finished grid has nothing more for Slurm.
    let o = csp()
        .args(["grid", "slurm", "--submit"])
        .arg(&grid)
        .output()
        .unwrap();
    assert!(
        o.status.success() && String::from_utf8_lossy(&o.stdout).contains("nothing to submit"),
        "{}",
        text(&o)
    );
    drop(cluster);
    eprintln!(
        "Slurm grid test: {:.1} s from start to stop",
        t0.elapsed().as_secs_f64()
    );
    let _ = std::fs::remove_dir_all(&state);
}
