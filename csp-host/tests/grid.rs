//! `csp grid` through the real binary, on this machine's cores: a 4-run grid is run with
//! `--jobs 2`, stopped with SIGINT mid-way, run again and killed with SIGKILL mid-way (its
//! children go on alone), then run to the end; every run must have finished exactly once, with
//! the metrics of a lone `csp train` of the same seed and settings. Re-planning, the report and
//! the refusals (a changed setting, a deleted run folder, no sbatch) are checked on the
//! committed smoke grid.

mod common;

use common::metrics_without_wall;
use csp_test_kit::snapshot;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

fn csp() -> Command {
    Command::new(env!("CARGO_BIN_EXE_csp"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("csp-grid-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn ok(what: &str, o: &Output) -> String {
    assert!(
        o.status.success(),
        "{what} failed: {}\n{}",
        String::from_utf8_lossy(&o.stderr),
        String::from_utf8_lossy(&o.stdout)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// The one `error: ` line of a failed command.
fn error_line(what: &str, o: &Output) -> String {
    assert!(!o.status.success(), "{what} succeeded");
    let e = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(
        e.starts_with("error: ") && e.trim_end().lines().count() == 1 && !e.contains("panicked"),
        "{what}: not one error line: {e}"
    );
    e
}

/// Seconds-long runs ([`common::TINY`]) of 8 iterations of 40 gradient steps, with a checkpoint
/// after every one.
fn settings() -> Vec<String> {
    common::TINY
        .iter()
        .map(|kv| match kv.split_once('=') {
            Some(("schedule.num_iterations", _)) => format!("schedule.num_iterations={ITERATIONS}"),
            Some(("schedule.checkpoint_every", _)) => "schedule.checkpoint_every=1".to_string(),
            Some(("schedule.num_train_steps_per_itr", _)) => {
                "schedule.num_train_steps_per_itr=40".to_string()
            }
            _ => kv.to_string(),
        })
        .collect()
}

const ITERATIONS: usize = 8;
const SEEDS: [u64; 2] = [3, 4];
const REWARD_SCALES: [&str; 2] = ["1", "5"];

/// The grid file of the 4-run grid: [`settings`] fixed, two seeds, two reward scales.
fn four_run_grid() -> String {
    let mut s = String::from(
        "envs = [\"cartpole-fl-ood\"]\npolicies = [\"pearl\"]\nseeds = [3, 4]\n[set]\n",
    );
    for kv in settings() {
        let (k, v) = kv.split_once('=').unwrap();
        let v = if v.contains(',') {
            format!("[{v}]")
        } else {
            v.to_string()
        };
        s.push_str(&format!("\"{k}\" = {v}\n"));
    }
    s.push_str("[axes]\n\"sac.reward_scale\" = [1, 5]\n");
    s
}

fn run_name(scale: &str, seed: u64) -> String {
    format!("cartpole-fl-ood__pearl__sac.reward_scale={scale}__s{seed}")
}

fn metrics_rows(run: &Path) -> usize {
    std::fs::read_to_string(run.join("metrics.csv"))
        .map(|t| t.lines().count().saturating_sub(1))
        .unwrap_or(0)
}

fn status_json(grid: &Path) -> serde_json::Value {
    let o = csp()
        .args(["grid", "status", "--json"])
        .arg(grid)
        .output()
        .unwrap();
    serde_json::from_str(&ok("csp grid status --json", &o)).unwrap()
}

fn states(grid: &Path) -> BTreeMap<String, String> {
    status_json(grid)["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            (
                r["name"].as_str().unwrap().to_string(),
                r["state"].as_str().unwrap().to_string(),
            )
        })
        .collect()
}

fn grid_run(grid: &Path) -> Child {
    csp()
        .args(["grid", "run", "--jobs", "2", "--quiet"])
        .arg(grid)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Waits until some run is part-way (at least one iteration, not finished) while fewer than
/// all are done, so that a kill lands mid-way.
fn wait_mid_way(grid: &Path, runs: &[PathBuf], child: &mut Child) {
    let t0 = Instant::now();
    loop {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the grid ended before it could be interrupted"
        );
        let rows: Vec<usize> = runs.iter().map(|r| metrics_rows(r)).collect();
        if rows.iter().any(|&n| (1..ITERATIONS - 1).contains(&n)) {
            return;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(300),
            "no run got going in {}: {rows:?}",
            grid.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn signal(child: &Child, sig: &str) {
    let s = Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .unwrap();
    assert!(s.success(), "kill {sig}");
}

#[test]
fn an_interrupted_and_killed_grid_finishes_every_run_once_as_lone_runs_do() {
    let d = tmp("four");
    let grid_file = d.join("grid.toml");
    std::fs::write(&grid_file, four_run_grid()).unwrap();
    let grid = d.join("grid");
    let plan = || {
        csp()
            .args(["grid", "plan"])
            .arg(&grid_file)
            .arg("--out")
            .arg(&grid)
            .output()
            .unwrap()
    };
    let out = ok("csp grid plan", &plan());
    assert!(out.contains("4 runs (4 new, 0 kept"), "{out}");
    let manifest = std::fs::read(grid.join("grid.json")).unwrap();
    let out = ok("csp grid plan (again)", &plan());
    assert!(out.contains("4 runs (0 new, 4 kept"), "{out}");
    assert_eq!(
        std::fs::read(grid.join("grid.json")).unwrap(),
        manifest,
        "planning twice changes nothing"
    );
    let runs: Vec<(String, u64, PathBuf)> = REWARD_SCALES
        .iter()
        .flat_map(|s| SEEDS.iter().map(move |&seed| (s.to_string(), seed)))
        .map(|(s, seed)| (s.clone(), seed, grid.join("runs").join(run_name(&s, seed))))
        .collect();
    let dirs: Vec<PathBuf> = runs.iter().map(|r| r.2.clone()).collect();
    for dir in &dirs {
        assert!(dir.join("config.toml").is_file(), "{}", dir.display());
    }

    // 1. SIGINT mid-way: the runner stops its children and says how to continue.
    let mut child = grid_run(&grid);
    wait_mid_way(&grid, &dirs, &mut child);
    signal(&child, "-INT");
    let o = child.wait_with_output().unwrap();
    let e = error_line("the interrupted grid run", &o);
    assert!(e.contains("interrupted") && e.contains("resumes"), "{e}");
    let st = states(&grid);
    assert!(
        st.values().any(|s| s == "interrupted"),
        "a run was stopped part-way: {st:?}"
    );
    assert!(
        st.values().all(|s| s != "running"),
        "SIGINT left no child running: {st:?}"
    );

    // 2. SIGKILL mid-way: the runner dies at once, its children train on alone.
    let mut child = grid_run(&grid);
    let before: Vec<usize> = dirs.iter().map(|r| metrics_rows(r)).collect();
    let t0 = Instant::now();
    loop {
        let now: Vec<usize> = dirs.iter().map(|r| metrics_rows(r)).collect();
        let moved = now
            .iter()
            .zip(&before)
            .any(|(n, b)| n > b && *n < ITERATIONS);
        if moved || child.try_wait().unwrap().is_some() {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(300), "no progress");
        std::thread::sleep(Duration::from_millis(20));
    }
    if child.try_wait().unwrap().is_none() {
        signal(&child, "-KILL");
    }
    let _ = child.wait();

    // 3. Run to the end: runs still trained by the killed runner's children are waited for,
    // the others resume or start.
    let o = grid_run(&grid).wait_with_output().unwrap();
    let out = ok("the last grid run", &o);
    eprintln!("the run after the SIGKILL:\n{out}");
    assert!(
        out.contains("of 4 runs done") && out.contains("0 failed"),
        "{out}"
    );
    let st = states(&grid);
    assert!(st.values().all(|s| s == "done"), "{st:?}");

    // Every run finished exactly once: its record, and each iteration once in its metrics.
    let mut resumed = 0;
    for dir in &dirs {
        let record: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("grid-run.json")).unwrap())
                .unwrap();
        assert_eq!(record["finishes"], 1, "{}: {record}", dir.display());
        assert_eq!(record["state"], "done");
        if record["starts"].as_u64().unwrap() > 1 {
            resumed += 1;
        }
        let text = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
        let its: Vec<usize> = text
            .lines()
            .skip(1)
            .map(|l| l.split(',').next().unwrap().parse().unwrap())
            .collect();
        assert_eq!(
            its,
            (0..ITERATIONS).collect::<Vec<_>>(),
            "{}",
            dir.display()
        );
    }
    assert!(resumed >= 1, "some run was resumed after the SIGINT");

    // A finished grid runs nothing.
    let out = ok(
        "a finished grid",
        &grid_run(&grid).wait_with_output().unwrap(),
    );
    assert!(out.contains("4 of 4 runs done (0 now, 4 before)"), "{out}");

    // Each run equals a lone `csp train` with the same seed and settings (two at a time).
    for pair in runs.chunks(2) {
        let children: Vec<(PathBuf, PathBuf, Child)> = pair
            .iter()
            .map(|(scale, seed, dir)| {
                let lone = d.join(format!("lone-{scale}-{seed}"));
                let mut c = csp();
                c.args(["train", "--env", "cartpole-fl-ood", "--policy", "pearl"]);
                c.args(["--seed", &seed.to_string(), "--quiet", "--out"])
                    .arg(&lone);
                for s in settings() {
                    c.args(["--set", &s]);
                }
                c.args(["--set", &format!("sac.reward_scale={scale}")]);
                let child = c
                    .stdout(Stdio::null())
                    .stderr(Stdio::piped())
                    .spawn()
                    .unwrap();
                (lone, dir.clone(), child)
            })
            .collect();
        for (lone, dir, child) in children {
            ok("lone csp train", &child.wait_with_output().unwrap());
            assert_eq!(
                metrics_without_wall(&dir),
                metrics_without_wall(&lone),
                "{} differs from the lone run",
                dir.display()
            );
        }
    }
    let _ = std::fs::remove_dir_all(d);
}

fn smoke() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/grid-smoke.toml")
}

#[test]
fn replanning_reporting_and_refusals_on_the_smoke_grid() {
    let d = tmp("smoke");
    let grid = d.join("grid");
    let plan = |file: &Path| {
        csp()
            .args(["grid", "plan"])
            .arg(file)
            .arg("--out")
            .arg(&grid)
            .output()
            .unwrap()
    };
    ok("plan smoke", &plan(&smoke()));
    let out = ok(
        "run smoke",
        &csp()
            .args(["grid", "run", "--jobs", "2"])
            .arg(&grid)
            .output()
            .unwrap(),
    );
    assert!(out.contains("2 of 2 runs done (2 now, 0 before)"), "{out}");
    assert!(out.contains("start  cartpole-fl-ood__csp__s0"), "{out}");
    let s0 = grid.join("runs/cartpole-fl-ood__csp__s0");
    let s1 = grid.join("runs/cartpole-fl-ood__csp__s1");
    let finished = (snapshot(&s0), snapshot(&s1));
    let text = std::fs::read_to_string(smoke()).unwrap();

    // More seeds: one run more, the finished ones as they were.
    let extended = d.join("extended.toml");
    std::fs::write(
        &extended,
        text.replace("seeds = [0, 1]", "seeds = [0, 1, 2]"),
    )
    .unwrap();
    let out = ok("plan extended", &plan(&extended));
    assert!(out.contains("3 runs (1 new, 2 kept"), "{out}");
    assert!(out.contains("new  cartpole-fl-ood__csp__s2"), "{out}");
    assert_eq!((snapshot(&s0), snapshot(&s1)), finished);

    // A changed setting of a planned run is refused by run and key; nothing changes.
    let before = snapshot(&grid);
    let changed = d.join("changed.toml");
    std::fs::write(
        &changed,
        text.replace(
            "\"schedule.num_train_steps_per_itr\" = 20",
            "\"schedule.num_train_steps_per_itr\" = 21",
        ),
    )
    .unwrap();
    let e = error_line("plan changed", &plan(&changed));
    assert!(
        e.contains("run cartpole-fl-ood__csp__s0")
            && e.contains("`schedule.num_train_steps_per_itr` from 20 to 21"),
        "{e}"
    );
    assert_eq!(snapshot(&grid), before, "a refused plan wrote nothing");

    // Status: per group, with the best return so far.
    let out = ok(
        "status",
        &csp().args(["grid", "status"]).arg(&grid).output().unwrap(),
    );
    assert!(
        out.contains("3 runs: 2 done, 0 running, 0 failed, 1 pending"),
        "{out}"
    );
    assert!(out.contains("cartpole-fl-ood csp"), "{out}");

    // No sbatch: one error line, the job script is there to submit elsewhere, the manifest and
    // the finished runs are untouched.
    let manifest = std::fs::read(grid.join("grid.json")).unwrap();
    let empty_path = d.join("no-tools");
    std::fs::create_dir_all(&empty_path).unwrap();
    let o = csp()
        .args(["grid", "slurm", "--submit", "--time", "10"])
        .arg(&grid)
        .env("PATH", &empty_path)
        .output()
        .unwrap();
    let e = error_line("slurm without sbatch", &o);
    assert!(e.contains("sbatch not found"), "{e}");
    let script = grid.join("slurm/job-1.sbatch");
    let script_text = std::fs::read_to_string(&script).unwrap();
    assert!(
        script_text.contains("#SBATCH --array=0-0")
            && script_text.contains("#SBATCH --time=10")
            && script_text.contains("cartpole-fl-ood__csp__s2'"),
        "one task, the unfinished run:\n{script_text}"
    );
    assert_eq!(std::fs::read(grid.join("grid.json")).unwrap(), manifest);
    assert_eq!((snapshot(&s0), snapshot(&s1)), finished);

    // The report of the finished runs: compare's outputs, the exported banks, the tables.
    let out = ok(
        "report",
        &csp().args(["grid", "report"]).arg(&grid).output().unwrap(),
    );
    assert!(out.contains("1 unfinished left out"), "{out}");
    let rep = grid.join("report/cartpole-fl-ood");
    for f in [
        "compare.png",
        "compare.svg",
        "compare.csv",
        "compare.md",
        "runs.csv",
        "summary.md",
        "banks/cartpole-fl-ood__csp__s0.bin",
        "banks/cartpole-fl-ood__csp__s1.bin",
        "cross/cartpole-fl-ood__csp__s0-bank.csv",
        "cross/cartpole-fl-ood__csp__s0-agent.csv",
        "cross/cartpole-fl-ood__csp__s1-agent.png",
    ] {
        assert!(rep.join(f).is_file(), "{f} missing");
    }
    let runs_csv = std::fs::read_to_string(rep.join("runs.csv")).unwrap();
    assert_eq!(runs_csv.lines().count(), 3, "{runs_csv}");
    for l in runs_csv.lines().skip(1) {
        let f: Vec<&str> = l.split(',').collect();
        let final_return: f64 = f[3].parse().unwrap();
        let exported: f64 = f[7].parse().unwrap();
        assert!(final_return.is_finite() && exported.is_finite(), "{l}");
        assert!(f[5].parse::<f64>().unwrap() >= 0.0, "selected paths: {l}");
        // The adaptation gains and the posterior separation of the crosses.
        let mostly: f64 = f[9].parse().unwrap();
        assert!(
            (0.0..=f[5].parse::<f64>().unwrap()).contains(&mostly),
            "{l}"
        );
        for (i, what) in [(10, "bank gain"), (11, "agent gain"), (12, "separation")] {
            assert!(f[i].parse::<f64>().unwrap().is_finite(), "{what}: {l}");
        }
    }
    // A run's bank gain is the mean gain of its matrix's rows.
    let cross =
        std::fs::read_to_string(rep.join("cross/cartpole-fl-ood__csp__s0-bank.csv")).unwrap();
    let gains: Vec<f64> = cross
        .lines()
        .skip(1)
        .map(|l| l.rsplit(',').next().unwrap().parse().unwrap())
        .collect();
    let row0: Vec<&str> = runs_csv.lines().nth(1).unwrap().split(',').collect();
    assert!(row0[0].ends_with("s0"), "{runs_csv}");
    let mean_gain = gains.iter().sum::<f64>() / gains.len() as f64;
    assert!(
        (row0[10].parse::<f64>().unwrap() - mean_gain).abs() < 1e-9,
        "{cross}"
    );
    let compare_csv = std::fs::read_to_string(rep.join("compare.csv")).unwrap();
    assert!(compare_csv.contains("\ncsp,0 1,"), "{compare_csv}");
    let summary = std::fs::read_to_string(rep.join("summary.md")).unwrap();
    assert!(summary.contains("| csp | 2 |"), "{summary}");
    let index = std::fs::read_to_string(grid.join("report/README.md")).unwrap();
    assert!(index.contains("## cartpole-fl-ood") && index.contains("compare.svg"));

    // A run folder deleted by hand: one error line naming it, before anything starts.
    std::fs::remove_dir_all(grid.join("runs/cartpole-fl-ood__csp__s2")).unwrap();
    for args in [
        vec!["grid", "run"],
        vec!["grid", "status"],
        vec!["grid", "slurm"],
    ] {
        let o = csp().args(&args).arg(&grid).output().unwrap();
        let e = error_line(&args.join(" "), &o);
        assert!(
            e.contains("cartpole-fl-ood__csp__s2") && e.contains("missing"),
            "{e}"
        );
    }
    assert_eq!((snapshot(&s0), snapshot(&s1)), finished);
    // Planning again brings it back, as a fresh run.
    let out = ok("plan after the deletion", &plan(&extended));
    assert!(out.contains("1 new, 2 kept"), "{out}");
    let _ = std::fs::remove_dir_all(d);
}
