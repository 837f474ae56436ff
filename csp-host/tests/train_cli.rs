//! `csp train` / `csp eval` through the real binary.

mod common;

use common::{TINY, metrics_without_wall, tiny_train};
use csp_host::envs::make_env;
use csp_host::nn::rng::seeded;
use csp_host::train::{RunDir, TrainError, Trainer};
use rand::Rng as _;
use std::path::{Path, PathBuf};
use std::process::Command;

fn csp() -> Command {
    Command::new(env!("CARGO_BIN_EXE_csp"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("csp-train-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn train(out: &Path, extra: &[&str]) -> std::process::Output {
    let mut c = tiny_train("pearl", 3, out);
    for s in extra {
        c.args(["--set", s]);
    }
    c.output().expect("csp runs")
}

fn ok(o: &std::process::Output) {
    assert!(
        o.status.success(),
        "stderr: {}\nstdout: {}",
        String::from_utf8_lossy(&o.stderr),
        String::from_utf8_lossy(&o.stdout)
    );
}

#[test]
fn tiny_run_writes_its_files_and_resume_continues_to_the_same_result() {
    let full = tmp("full");
    ok(&train(&full, &[]));
    for f in [
        "config.toml",
        "metrics.csv",
        "curve.png",
        "curve.svg",
        "checkpoint.bin",
    ] {
        assert!(full.join(f).exists(), "{f} missing");
    }
    let m = metrics_without_wall(&full);
    assert_eq!(m.len(), 5, "header + 4 iterations: {m:?}");
    assert!(m[0].starts_with("iteration,env_steps,test_return,train_return,q_loss,kl,policy_loss"));

    let split = tmp("split");
    ok(&train(&split, &[]));
    // Re-run the same thing in two pieces.
    let split2 = tmp("split2");
    let mut c = csp();
    c.args([
        "train",
        "--env",
        "cartpole-fl-ood",
        "--policy",
        "pearl",
        "--seed",
        "3",
        "--quiet",
        "--stop-after",
        "1",
        "--out",
    ])
    .arg(&split2);
    for s in TINY {
        c.args(["--set", s]);
    }
    ok(&c.output().unwrap());
    assert_eq!(metrics_without_wall(&split2).len(), 2);
    ok(&csp()
        .args(["train", "--quiet", "--resume"])
        .arg(&split2)
        .output()
        .unwrap());
    assert_eq!(metrics_without_wall(&split2), m);
    let a = Trainer::load(&RunDir::open(&full)).unwrap();
    let b = Trainer::load(&RunDir::open(&split2)).unwrap();
    assert_eq!(a.agent.state(), b.agent.state());
    assert_eq!(
        a.state.sac.as_ref().unwrap().state(),
        b.state.sac.as_ref().unwrap().state()
    );
    assert_eq!(metrics_without_wall(&split), m, "same seed, same result");
    for d in [full, split, split2] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// Mean return of uniformly random actions on the test tasks (one episode per task).
fn random_policy_return() -> f64 {
    let mut env = make_env("cartpole-fl-ood", 3).unwrap();
    let mut rng = seeded(99, 0);
    let ntrain = env.num_train_tasks();
    let ntasks = env.tasks().len();
    let mut total = 0.0;
    let mut episodes = 0;
    for t in ntrain..ntasks {
        env.set_task(t).unwrap();
        for _ in 0..5 {
            env.reset(rng.random());
            loop {
                let s = env.step(&[rng.random_range(-1.0..1.0)]).unwrap();
                total += s.reward;
                if s.terminated || s.truncated {
                    break;
                }
            }
            episodes += 1;
        }
    }
    total / episodes as f64
}

/// Five iterations of the quick preset (about a minute on one core): PEARL's test return on the
/// out-of-distribution tasks is well above a random policy's. Seed 3, measured: 85.8 against
/// 39.4 for random actions; the assertion asks for 1.5x.
#[test]
fn a_short_run_beats_a_random_policy() {
    let out = tmp("learn");
    let mut c = csp();
    c.args([
        "train",
        "--env",
        "cartpole-fl-ood",
        "--policy",
        "pearl",
        "--preset",
        "quick",
        "--seed",
        "3",
        "--quiet",
        "--out",
    ])
    .arg(&out);
    for s in [
        "schedule.num_iterations=5",
        "eval.every=5",
        "schedule.checkpoint_every=5",
    ] {
        c.args(["--set", s]);
    }
    ok(&c.output().unwrap());
    let text = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let last = text.lines().last().unwrap();
    let test_return: f64 = last.split(',').nth(3).unwrap().parse().unwrap();
    let random = random_policy_return();
    eprintln!("trained {test_return} vs random {random}");
    assert!(
        test_return > 1.5 * random,
        "trained {test_return} vs random {random}"
    );
    let _ = std::fs::remove_dir_all(out);
}

#[test]
fn errors_name_the_problem() {
    let out = tmp("errors");
    let o = csp()
        .args(["train", "--env", "cartpole-fl-ood", "--out"])
        .arg(&out)
        .args(["--set", "metabatch=2"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("metabatch") && e.contains("meta_batch"), "{e}");

    let o = csp()
        .args(["train", "--env", "cartpole-fl-ood", "--out"])
        .arg(&out)
        .args(["--set", "sac.soft_target_tau=0"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("soft_target_tau"));

    let o = csp()
        .args([
            "train",
            "--env",
            "cartpole-fl-ood",
            "--policy",
            "hyperx",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("hyperx") && e.contains("valid policies:") && e.contains("pearl"),
        "{e}"
    );

    let o = csp()
        .args([
            "train",
            "--env",
            "pendulum-params",
            "--policy",
            "lqr",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("not available"));

    // A run folder is never overwritten without --force.
    ok(&csp()
        .args([
            "train",
            "--env",
            "cartpole-fl-ood",
            "--policy",
            "lqr",
            "--quiet",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap());
    let o = csp()
        .args([
            "train",
            "--env",
            "cartpole-fl-ood",
            "--policy",
            "lqr",
            "--quiet",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--force"));
    ok(&csp()
        .args([
            "train",
            "--env",
            "cartpole-fl-ood",
            "--policy",
            "lqr",
            "--quiet",
            "--force",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap());
    let _ = std::fs::remove_dir_all(out);
}

/// A run whose networks diverge stops at the first non-finite loss, names it, and keeps the
/// checkpoint it had: the NaN never reaches a saved file.
#[test]
fn a_diverging_run_stops_at_the_first_non_finite_loss_and_keeps_its_checkpoint() {
    // Through the library: a finished tiny run (checkpoint at iteration 4), extended by two
    // iterations, with the critics' output biases set to NaN.
    let out = tmp("diverge");
    ok(&train(&out, &[]));
    let dir = RunDir::open(&out);
    let mut t = Trainer::resume(&dir).unwrap();
    t.extend(&dir, 6).unwrap();
    let nets = t.agent.nets.as_mut().unwrap();
    let mut poisoned = nets.state();
    // The output layer's: a NaN in a hidden layer would be swallowed by the ReLU.
    let output = poisoned.qf.last_mut().unwrap();
    assert!(output.name.ends_with(".b2"), "{}", output.name);
    output.values.fill(f32::NAN);
    nets.load_state(&poisoned).unwrap();
    let checkpoint = std::fs::read(out.join("checkpoint.bin")).unwrap();
    let metrics = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let err = t.run(&dir, None, &mut |_| {}).unwrap_err();
    let message = err.to_string();
    match err {
        TrainError::Diverged {
            iteration,
            step,
            term,
            value,
            finite_batch,
            checkpoint,
        } => {
            assert_eq!((iteration, step, term), (4, 0, "q_loss"), "{message}");
            assert!(value.is_nan() && finite_batch, "{message}");
            assert_eq!(checkpoint, Some(4), "{message}");
        }
        e => panic!("not a divergence: {e}"),
    }
    assert!(
        message.starts_with("training diverged at iteration 4, gradient step 0: `q_loss` is NaN")
            && message.contains("every value of its minibatch was finite")
            && message.contains("keeps its checkpoint of iteration 4"),
        "{message}"
    );
    assert_eq!(
        std::fs::read(out.join("checkpoint.bin")).unwrap(),
        checkpoint
    );
    assert_eq!(
        std::fs::read_to_string(out.join("metrics.csv")).unwrap(),
        metrics
    );
    // The checkpoint still resumes, at the iteration it was saved.
    assert_eq!(Trainer::resume(&dir).unwrap().state.iteration, 4);

    // Through the binary: a critic learning rate that throws the weights to 1e38 in one step.
    let out2 = tmp("diverge-cli");
    let o = train(&out2, &["sac.qf_lr=1e38"]);
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(e.lines().count(), 1, "{e}");
    assert!(
        e.starts_with("error: training diverged at iteration 0, gradient step ")
            && e.contains("the run folder has no checkpoint yet")
            && e.contains("sac.qf_lr"),
        "{e}"
    );
    assert!(!out2.join("checkpoint.bin").exists());
    let _ = std::fs::remove_dir_all(out);
    let _ = std::fs::remove_dir_all(out2);
}

/// `csp compare` averages the seeds of one setting and gives runs of one policy with different
/// settings a curve each, named by the keys that differ.
#[test]
fn compare_keeps_the_settings_of_one_policy_apart() {
    let d = tmp("compare-settings");
    let runs = [("s1", 1, "1"), ("s2", 2, "1"), ("r5", 1, "5")];
    for (name, seed, scale) in runs {
        let mut c = tiny_train("pearl", seed, &d.join(name));
        c.args(["--set", &format!("sac.reward_scale={scale}")]);
        ok(&c.output().unwrap());
    }
    let o = csp()
        .arg("compare")
        .args(runs.map(|(name, _, _)| d.join(name)))
        .arg("--out")
        .arg(d.join("out"))
        .output()
        .unwrap();
    ok(&o);
    let table = std::fs::read_to_string(d.join("out/compare.md")).unwrap();
    let rows: Vec<&str> = table.lines().skip(2).collect();
    assert_eq!(rows.len(), 2, "{table}");
    assert!(
        rows[0].starts_with("| pearl (sac.reward_scale=1.0) | 1, 2 |"),
        "{table}"
    );
    assert!(
        rows[1].starts_with("| pearl (sac.reward_scale=5.0) | 1 |"),
        "{table}"
    );
    let _ = std::fs::remove_dir_all(d);
}

#[test]
fn lqr_is_evaluated_with_the_protocol_and_eval_prints_per_task_returns() {
    let out = tmp("lqr");
    ok(&csp()
        .args([
            "train",
            "--env",
            "cartpole-fl-ood",
            "--policy",
            "lqr",
            "--quiet",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap());
    let o = csp().arg("eval").arg(&out).output().unwrap();
    ok(&o);
    let s = String::from_utf8_lossy(&o.stdout);
    // Ten OOD test tasks (40..49), one line each, and the mean.
    for t in 40..50 {
        assert!(s.contains(&format!("task {t} force_mag=")), "{s}");
    }
    assert!(s.contains("mean"));
    let _ = std::fs::remove_dir_all(out);
}

#[test]
fn config_prints_what_train_records() {
    let o = csp()
        .args(["config", "--env", "cartpole-fl-ood", "--policy", "csp"])
        .args(["--set", "csp.spls=0.1", "--seed", "4"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8(o.stdout).unwrap();
    let cfg = csp_host::config::RunConfig::from_toml(&text).unwrap();
    assert_eq!(cfg.train.csp.spls, 0.1);
    assert_eq!(cfg.train.schedule.num_iterations, 60, "the quick preset");
    assert_eq!(cfg.train.sac.discount, 0.99, "a default");
    assert_eq!((cfg.seed, cfg.policy.name()), (4, "csp"));
    assert!(
        text.contains("[csp]\n") && text.contains("hidden = [64, 64]"),
        "{text}"
    );
    let o = csp()
        .args([
            "config",
            "--env",
            "cartpole-fl-ood",
            "--set",
            "csp.arch=arch9",
        ])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.starts_with("error: ") && e.contains("csp.arch") && e.contains("arch1"),
        "{e}"
    );
}

#[test]
fn resume_with_iterations_continues_a_finished_run_as_if_planned_longer() {
    // Every column but the returns: the short run evaluates its last iteration, the long one
    // only on the evaluation schedule, and evaluation does not touch the training state.
    let training = |d: &Path| -> Vec<String> {
        metrics_without_wall(d)
            .iter()
            .map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                [&f[..2], &f[4..]].concat().join(",")
            })
            .collect()
    };
    let long = tmp("long");
    ok(&train(&long, &[]));
    let short = tmp("short");
    ok(&train(&short, &["schedule.num_iterations=2"]));
    assert_eq!(metrics_without_wall(&short).len(), 3);

    // Below what is done: one error line, and the run is untouched.
    let before = std::fs::read(short.join("checkpoint.bin")).unwrap();
    let o = csp()
        .args(["train", "--quiet", "--iterations", "1", "--resume"])
        .arg(&short)
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("cannot extend the run to 1 iterations: the run has done 2 already"),
        "{err}"
    );
    assert_eq!(std::fs::read(short.join("checkpoint.bin")).unwrap(), before);

    ok(&csp()
        .args(["train", "--quiet", "--iterations", "4", "--resume"])
        .arg(&short)
        .output()
        .unwrap());
    assert_eq!(training(&short), training(&long));
    let config = std::fs::read_to_string(short.join("config.toml")).unwrap();
    assert!(config.contains("num_iterations = 4"), "{config}");
    let a = Trainer::load(&RunDir::open(&long)).unwrap();
    let b = Trainer::load(&RunDir::open(&short)).unwrap();
    assert_eq!(a.agent.state(), b.agent.state());
    assert_eq!(b.cfg.train.schedule.num_iterations, 4);
    for d in [long, short] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn a_learned_alpha_is_a_metrics_column_and_survives_a_resume_exactly() {
    let learn = ["sac.learn_alpha=true", "sac.target_entropy_per_action=-1"];
    let full = tmp("alpha-full");
    ok(&train(&full, &learn));
    let m = metrics_without_wall(&full);
    let header: Vec<&str> = m[0].split(',').collect();
    let col = header
        .iter()
        .position(|&c| c == "alpha")
        .expect("an alpha column");
    let alphas: Vec<f64> = m[1..]
        .iter()
        .map(|l| l.split(',').nth(col).unwrap().parse().unwrap())
        .collect();
    assert!(
        alphas.iter().all(|&a| a > 0.0 && a.is_finite()),
        "{alphas:?}"
    );
    // Every step moves log alpha by about the learning rate, so the iterations' means differ.
    assert!(alphas.windows(2).all(|w| w[0] != w[1]), "{alphas:?}");
    let config = std::fs::read_to_string(full.join("config.toml")).unwrap();
    assert!(config.contains("learn_alpha = true"), "{config}");

    // Stopped after one iteration and resumed, the run ends with the same rows and the same
    // learned alpha, so the checkpoint keeps it with its Adam moments.
    let split = tmp("alpha-split");
    let mut c = tiny_train("pearl", 3, &split);
    for s in learn {
        c.args(["--set", s]);
    }
    ok(&c.args(["--stop-after", "1"]).output().unwrap());
    ok(&csp()
        .args(["train", "--quiet", "--resume"])
        .arg(&split)
        .output()
        .unwrap());
    assert_eq!(metrics_without_wall(&split), m);
    let a = Trainer::load(&RunDir::open(&full)).unwrap();
    let b = Trainer::load(&RunDir::open(&split)).unwrap();
    let (sa, sb) = (a.state.sac.as_ref().unwrap(), b.state.sac.as_ref().unwrap());
    assert_eq!(sa.state(), sb.state());
    assert!(sa.state().alpha.is_some());
    assert_ne!(
        sa.alpha(),
        a.cfg.train.sac.alpha,
        "alpha moved from its start"
    );
    for d in [full, split] {
        let _ = std::fs::remove_dir_all(d);
    }
}
