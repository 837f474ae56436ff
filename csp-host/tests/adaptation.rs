//! The adaptation measures through the real binary: the context-free control, the cross-context
//! matrices of `csp export --cross` and `csp eval --cross`, and `csp eval --bank`.

mod common;

use common::TINY;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn csp() -> Command {
    Command::new(env!("CARGO_BIN_EXE_csp"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("csp-adaptation-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn ok(o: &Output) -> String {
    assert!(
        o.status.success(),
        "stderr: {}\nstdout: {}",
        String::from_utf8_lossy(&o.stderr),
        String::from_utf8_lossy(&o.stdout)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn train_csp(out: &Path, extra: &[&str]) {
    let mut c = csp();
    c.args([
        "train",
        "--env",
        "cartpole-fl-ood",
        "--policy",
        "csp",
        "--seed",
        "2",
        "--quiet",
        "--out",
    ])
    .arg(out);
    for s in TINY.iter().chain(extra) {
        c.args(["--set", s]);
    }
    ok(&c.output().expect("csp runs"));
}

/// The rows of a cross-matrix CSV: (task, returns per policy, own, others' mean, gain).
fn cross_rows(path: &Path) -> Vec<(usize, Vec<f64>, f64, f64, f64)> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let policies = header.iter().filter(|h| h.starts_with("policy_")).count();
    assert_eq!(header.len(), 2 + policies + 3, "{header:?}");
    lines
        .map(|l| {
            // The parameters column is quoted and holds no comma.
            let f: Vec<&str> = l.split(',').collect();
            let num = |s: &str| s.parse::<f64>().unwrap();
            let returns: Vec<f64> = f[2..2 + policies].iter().map(|s| num(s)).collect();
            let n = f.len();
            (
                num(f[0]) as usize,
                returns,
                num(f[n - 3]),
                num(f[n - 2]),
                num(f[n - 1]),
            )
        })
        .collect()
}

/// Each task's posterior variances from a `posteriors.csv` (columns `var_0`, `var_1`, ...).
fn posterior_variances(path: &Path) -> Vec<Vec<f64>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let vars = header.iter().filter(|h| h.starts_with("var_")).count();
    assert!(vars > 0, "{header:?}");
    lines
        .map(|l| {
            // The parameters column is quoted and holds no comma.
            let f: Vec<&str> = l.split(',').collect();
            f[f.len() - vars..]
                .iter()
                .map(|v| v.parse::<f64>().unwrap())
                .collect()
        })
        .collect()
}

/// The formula lines of `csp show`, per context.
fn formulas(bank: &Path) -> Vec<String> {
    let s = ok(&csp()
        .args(["show", "--env", "cartpole-fl-ood"])
        .arg(bank)
        .output()
        .unwrap());
    s.lines()
        .filter(|l| l.trim_start().starts_with("a0 = "))
        .map(str::to_string)
        .collect()
}

#[test]
fn the_context_free_control_exports_one_policy_for_every_task_and_gains_nothing() {
    let dir = tmp("free");
    let run = dir.join("run");
    train_csp(&run, &["encoder.context_free=true"]);
    let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(config.contains("context_free = true"), "{config}");
    // `csp compare` keeps the control apart from contextual runs of the same policy.
    let s = ok(&csp()
        .arg("compare")
        .arg(&run)
        .arg("--out")
        .arg(dir.join("compare"))
        .output()
        .unwrap());
    assert!(s.starts_with("csp-context-free "), "{s}");

    // Threshold masks are deterministic: with z held at zero every task gets the same formula.
    let bank = dir.join("bank.bin");
    let cross = dir.join("cross");
    let s = ok(&csp()
        .arg("export")
        .arg(&run)
        .args(["--mask", "threshold", "--episodes", "1", "--out"])
        .arg(&bank)
        .arg("--cross")
        .arg(&cross)
        .output()
        .unwrap());
    assert!(
        s.contains("adaptation gain of the exported policies"),
        "{s}"
    );
    let f = formulas(&bank);
    assert_eq!(f.len(), 10, "{f:?}");
    assert!(f.iter().all(|x| *x == f[0]), "{f:?}");

    // So every row of both matrices is constant and every gain is exactly zero.
    for file in ["cross.csv", "cross-agent.csv"] {
        let rows = cross_rows(&cross.join(file));
        assert_eq!(rows.len(), 10, "{file}");
        for (i, (task, returns, own, others, gain)) in rows.iter().enumerate() {
            assert_eq!(*task, 40 + i, "{file}: test tasks in order");
            assert_eq!(returns.len(), 10);
            assert!(
                returns.iter().all(|r| r == own),
                "{file} row {i}: {returns:?}"
            );
            assert_eq!((*others, *gain), (*own, 0.0), "{file} row {i}");
        }
        for ext in ["png", "svg"] {
            let stem = file.trim_end_matches(".csv");
            assert!(
                cross.join(format!("{stem}.{ext}")).is_file(),
                "{stem}.{ext}"
            );
        }
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_contextual_run_crosses_its_contexts_and_its_bank_evaluates_alone() {
    let dir = tmp("ctx");
    let run = dir.join("run");
    train_csp(&run, &[]);
    let bank = dir.join("bank.bin");
    let cross = dir.join("cross");
    ok(&csp()
        .arg("export")
        .arg(&run)
        .args(["--mask", "threshold", "--episodes", "2", "--out"])
        .arg(&bank)
        .arg("--cross")
        .arg(&cross)
        .output()
        .unwrap());
    // Masks judged by rollouts of the compiled policy on the task.
    let s = ok(&csp()
        .arg("export")
        .arg(&run)
        .args(["--mask", "rollout-best-of-3", "--compare", "threshold"])
        .args(["--episodes", "1", "--out"])
        .arg(dir.join("rollout.bin"))
        .output()
        .unwrap());
    assert!(
        s.contains("rollout-best-of-3: ") && s.contains("threshold: "),
        "{s}"
    );
    // `--compare none` measures the chosen mask alone.
    let s = ok(&csp()
        .arg("export")
        .arg(&run)
        .args(["--compare", "none", "--episodes", "1", "--out"])
        .arg(dir.join("alone.bin"))
        .output()
        .unwrap());
    assert!(
        s.contains("threshold: ") && !s.contains("bernoulli: ") && !s.contains("best-of-8: "),
        "{s}"
    );
    // What one sampled mask changes against the threshold: every probability is strictly
    // between 0 and 1, so a sample changes something. (This tiny run has not pruned yet: every
    // weight is still selected, and some of them are dropped.)
    let line = s
        .lines()
        .find(|l| l.starts_with("one Bernoulli mask"))
        .unwrap_or_else(|| panic!("no mask-noise line in {s}"));
    let numbers: Vec<f64> = line
        .split([' ', '(', ')', ';', ','])
        .filter_map(|w| w.parse().ok())
        .collect();
    let [dropped, switched_on, largest] = numbers[..] else {
        panic!("three numbers in {line}");
    };
    assert!(
        dropped >= 0.0 && switched_on >= 0.0 && dropped + switched_on > 0.0 && largest >= 0.0,
        "{line}"
    );
    // With the protocol's whole online context (the exploration, then trajectories on posterior
    // samples up to `eval.num_steps_per_eval` steps) each posterior is inferred from more
    // transitions than from the exploration alone. The encoder's posterior is a product of one
    // Gaussian factor per transition, so it is narrower. The first task's exploration
    // trajectories are the same in both (the same seed, nothing drawn before them), so there
    // every dimension's variance is strictly smaller; later tasks start from other random states.
    let protocol = dir.join("cross-protocol");
    let s = ok(&csp()
        .arg("export")
        .arg(&run)
        .args([
            "--context",
            "protocol",
            "--compare",
            "none",
            "--episodes",
            "1",
        ])
        .arg("--out")
        .arg(dir.join("protocol.bin"))
        .arg("--cross")
        .arg(&protocol)
        .output()
        .unwrap());
    assert!(s.contains("threshold: "), "{s}");
    let (explored, whole) = (
        posterior_variances(&cross.join("posteriors.csv")),
        posterior_variances(&protocol.join("posteriors.csv")),
    );
    assert_eq!((explored.len(), whole.len()), (10, 10));
    assert!(
        whole[0].iter().zip(&explored[0]).all(|(w, e)| w < e),
        "first task: {:?} against {:?}",
        whole[0],
        explored[0]
    );
    let mean = |v: &[Vec<f64>]| v.iter().flatten().sum::<f64>() / v.len() as f64;
    assert!(
        mean(&whole) < mean(&explored),
        "{whole:?} against {explored:?}"
    );

    // The context reaches the formula: z differs per task, and so do the coefficients.
    let f = formulas(&bank);
    assert!(f.iter().any(|x| *x != f[0]), "{f:?}");
    // The matrix's bookkeeping: own = diagonal, others = mean of the rest, gain = the difference.
    let rows = cross_rows(&cross.join("cross.csv"));
    for (i, (_, returns, own, others, gain)) in rows.iter().enumerate() {
        assert_eq!(returns[i], *own);
        let rest: f64 = returns
            .iter()
            .enumerate()
            .filter(|(j, _)| *j != i)
            .map(|(_, r)| r)
            .sum();
        assert!((rest / 9.0 - others).abs() < 1e-9);
        assert!((own - others - gain).abs() < 1e-9);
    }

    // `csp eval --cross` crosses the full agent in the same way.
    let eval_cross = dir.join("eval-cross");
    let s = ok(&csp()
        .arg("eval")
        .arg(&run)
        .args(["--episodes", "1", "--json", "--cross"])
        .arg(&eval_cross)
        .output()
        .unwrap());
    let v: serde_json::Value = serde_json::from_str(s.trim()).unwrap();
    assert_eq!(v["policy"], "csp");
    assert!(v["posterior_separation"].as_f64().unwrap() > 0.0, "{v}");
    assert_eq!(v["per_task"].as_array().unwrap().len(), 10);
    assert!(v["adaptation_gain"].is_f64(), "{v}");
    assert_eq!(cross_rows(&eval_cross.join("cross-agent.csv")).len(), 10);

    // The bank alone, on the tasks its contexts describe.
    let s = ok(&csp()
        .args([
            "eval",
            "--env",
            "cartpole-fl-ood",
            "--episodes",
            "2",
            "--json",
            "--bank",
        ])
        .arg(&bank)
        .output()
        .unwrap());
    let v: serde_json::Value = serde_json::from_str(s.trim()).unwrap();
    let per_task = v["per_task"].as_array().unwrap();
    assert_eq!(per_task.len(), 10);
    let mut sum = 0.0;
    for (i, t) in per_task.iter().enumerate() {
        assert_eq!(t["context"], 40 + i as u64);
        let p = t["params"].as_object().unwrap();
        let keys: Vec<&str> = p.keys().map(String::as_str).collect();
        assert_eq!(keys, ["force_mag", "length"]);
        let returns: Vec<f64> = t["returns"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r.as_f64().unwrap())
            .collect();
        assert_eq!(returns.len(), 2);
        let mean = t["mean_return"].as_f64().unwrap();
        assert!((mean - (returns[0] + returns[1]) / 2.0).abs() < 1e-9);
        assert!(
            returns.iter().all(|r| (1.0..=200.0).contains(r)),
            "{returns:?}"
        );
        sum += mean;
    }
    assert!((v["mean_return"].as_f64().unwrap() - sum / 10.0).abs() < 1e-9);
    let _ = std::fs::remove_dir_all(dir);
}
