//! `csp probe`: a fresh policy against a finished run's frozen critics, through the library and
//! through the binary.

mod common;

use common::{TINY, tiny_train};
use csp_host::policies::PolicyKind;
use csp_host::train::probe::{Probe, ProbeOptions};
use csp_host::train::{TrainOptions, Trainer, run_config};
use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("csp-probe-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A trained tiny PEARL run on CartPole, in memory.
fn donor() -> Trainer {
    donor_of("pearl")
}

/// A trained tiny run of `policy` on CartPole, in memory.
fn donor_of(policy: &str) -> Trainer {
    let cfg = run_config(&TrainOptions {
        env: "cartpole-fl-ood".into(),
        policy: policy.into(),
        preset: "quick".into(),
        seed: 5,
        overrides: TINY.iter().map(|s| s.to_string()).collect(),
        out: PathBuf::new(),
        force: false,
        threads: 1,
    })
    .unwrap();
    let mut t = Trainer::new(cfg).unwrap();
    for _ in 0..t.total_iterations() {
        t.run_iteration(Instant::now()).unwrap();
    }
    t
}

fn options(policy: PolicyKind) -> ProbeOptions {
    ProbeOptions {
        policy,
        steps: 60,
        eval_every: 30,
        seed: 1,
        warm: false,
        overrides: vec!["eval.train_tasks=2".into()],
    }
}

#[test]
fn the_probe_trains_only_the_fresh_policy_and_repeats_for_a_seed() {
    let d = donor();
    let nets_before = d.agent.nets.as_ref().unwrap().state();
    let mut probe = Probe::new(d, options(PolicyKind::Csp)).unwrap();
    let fresh = probe.agent().policy.trainable().unwrap().snapshot();
    let rows = probe.run(|_| {}).unwrap();

    // Before the first step, then every 30 of 60 steps, each with its evaluations.
    let steps: Vec<usize> = rows.iter().map(|r| r.step).collect();
    assert_eq!(steps, [0, 30, 60]);
    assert!(rows[0].terms.is_empty());
    for r in &rows {
        assert!(r.test_return.is_some_and(f64::is_finite), "{r:?}");
        assert!(r.train_return.is_some_and(f64::is_finite), "{r:?}");
        assert!(r.selected_paths.is_some_and(|p| p > 0.0), "{r:?}");
    }
    let names: Vec<&str> = rows[1].terms.iter().map(|(n, _)| *n).collect();
    assert_eq!(
        names,
        [
            "policy_loss",
            "log_pi",
            "q_pi",
            "csp_select",
            "csp_constrain",
            "csp_penalty",
            "csp_l1"
        ]
    );
    // The tiny schedule has 30 steps per iteration: CSP's annealing follows it.
    assert_eq!(
        rows.iter().map(|r| r.iteration).collect::<Vec<_>>(),
        [0, 1, 2]
    );

    // The critics and the encoder are the donor's, untouched; the policy moved.
    assert_eq!(probe.agent().nets.as_ref().unwrap().state(), nets_before);
    let trained = probe.agent().policy.trainable().unwrap().snapshot();
    assert_ne!(trained, fresh);

    // The same seed gives the same rows.
    let mut again = Probe::new(donor(), options(PolicyKind::Csp)).unwrap();
    assert_eq!(again.run(|_| {}).unwrap(), rows);
}

#[test]
fn a_warm_probe_continues_the_donors_policy_on_its_schedule() {
    let d = donor_of("csp");
    let done = d.state.iteration;
    let own = d.agent.policy.trainable().unwrap().snapshot();
    let mut opts = options(PolicyKind::Csp);
    opts.warm = true;
    opts.overrides.push("csp.grad_norm=100".into());
    let mut probe = Probe::new(d, opts.clone()).unwrap();
    assert_eq!(probe.agent().policy.trainable().unwrap().snapshot(), own);
    assert_eq!(probe.config().train.csp.grad_norm, 100.0);
    let rows = probe.run(|_| {}).unwrap();
    assert_eq!(
        rows.iter().map(|r| r.iteration).collect::<Vec<_>>(),
        [done, done + 1, done + 2]
    );
    assert_ne!(probe.agent().policy.trainable().unwrap().snapshot(), own);

    // Only the donor's own kind continues, and only with parameters of the same shapes.
    let mut other = opts.clone();
    other.policy = PolicyKind::Pearl;
    let err = Probe::new(donor_of("csp"), other)
        .err()
        .expect("another kind");
    assert!(err.to_string().contains("--warm continues"), "{err}");
    let mut reshaped = opts;
    reshaped.overrides.push("csp.std_hidden=8".into());
    let err = Probe::new(donor_of("csp"), reshaped)
        .err()
        .expect("another shape");
    assert!(err.to_string().contains("cannot change"), "{err}");
}

#[test]
fn the_probe_refuses_what_it_cannot_train() {
    let err = Probe::new(donor(), options(PolicyKind::Lqr))
        .err()
        .expect("lqr has no trained policy");
    assert!(err.to_string().contains("not a trained policy"), "{err}");
    let mut bad = options(PolicyKind::Csp);
    bad.overrides = vec!["csp.grad_norm=-1".into()];
    let err = Probe::new(donor(), bad).err().expect("a bad override");
    assert!(err.to_string().contains("csp.grad_norm"), "{err}");
}

/// A fresh policy that diverges stops the probe at its first non-finite loss, named.
#[test]
fn a_diverging_probe_stops_with_an_error_that_names_the_step() {
    let mut wild = options(PolicyKind::Pearl);
    wild.overrides.push("sac.policy_lr=1e38".into());
    let err = Probe::new(donor(), wild)
        .unwrap()
        .run(|_| {})
        .expect_err("a learning rate of 1e38 diverges");
    let e = err.to_string();
    assert!(
        e.starts_with("probe: the fresh policy diverged at step ") && e.contains("sac.policy_lr"),
        "{e}"
    );
}

#[test]
fn csp_probe_writes_its_files_and_leaves_the_donor_alone() {
    let run = tmp("donor");
    let o = tiny_train("pearl", 2, &run)
        .args(["--threads", "1"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let listing = |dir: &PathBuf| {
        let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| {
                let e = e.unwrap();
                (
                    e.file_name().to_string_lossy().into_owned(),
                    std::fs::read(e.path()).unwrap(),
                )
            })
            .collect();
        v.sort();
        v
    };
    let before = listing(&run);

    let out = tmp("out");
    let probe = |extra: &[&str]| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_csp"));
        c.arg("probe").arg(&run);
        if !extra.contains(&"--policy") {
            c.args(["--policy", "csp"]);
        }
        c.args(["--steps", "40", "--eval-every", "20", "--quiet"]);
        c.args(extra);
        c.output().unwrap()
    };
    let o = probe(&["--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("40 steps: test return"), "{stdout}");
    for f in [
        "probe.csv",
        "probe.toml",
        "probe-return.svg",
        "probe-return.png",
        "probe-q.svg",
        "probe-q.png",
    ] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    let csv = std::fs::read_to_string(out.join("probe.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 4, "header and steps 0, 20, 40: {csv}");
    assert!(lines[0].starts_with(
        "step,iteration,test_return,train_return,selected_paths,policy_loss,log_pi,q_pi,csp_select"
    ));
    let toml = std::fs::read_to_string(out.join("probe.toml")).unwrap();
    assert!(toml.contains("policy = \"csp\""), "{toml}");
    assert!(
        toml.starts_with("# csp probe ") && toml.lines().next().unwrap().contains("--steps 40"),
        "{toml}"
    );
    assert_eq!(listing(&run), before, "the donor's folder is unchanged");

    // An existing output folder is refused, and so is the donor's own folder.
    let o = probe(&["--out", out.to_str().unwrap()]);
    assert!(!o.status.success());
    let o = probe(&["--out", run.to_str().unwrap(), "--force"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("donor"), "{err}");
    assert_eq!(listing(&run), before);
    let o = probe(&["--out", tmp("lqr").to_str().unwrap(), "--policy", "nope"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.starts_with("error:") && err.contains("unknown policy"),
        "{err}"
    );
    for d in [run, out] {
        let _ = std::fs::remove_dir_all(d);
    }
}
